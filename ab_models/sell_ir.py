"""The SELL block loop of ``sell.forces_sell`` written as explicit vector LLVM IR.

LLVM's own vectorisers do not find the layout's natural vector: the lanes of a block are
LANES different agents, and entry k of all of them is one vector. Left to itself LLVM
vectorises each agent's entry loop (4 entries at a time, the lanes as separate chains, a
scalar remainder per block). Here one Numba intrinsic, ``block_forces(lanes)``, emits the
loop over a block's entries with every quantity a <lanes x double> vector: one vector load
of the entries' neighbour indices, three gathers of their positions, the pair force of the
lanes side by side, and at the end one masked scatter of the lanes' forces into ``out``.

The physics is written with the small operator wrapper ``_Vec`` below so that it reads
like the Numba kernels (``kernels.forces_nl_fast``); the formulas and their order are
the same. Floating-point flags are the kernels' own (``kernels.FASTMATH``: contract,
reassoc, arcp, nsz; no nnan/ninf, so NaN and infinity propagate to the blow-up check).
Each lane sums its own entries in order, so an agent's force does not depend on the
block it sits in, the window or the thread count (bitwise).

``host_lanes()`` gives 8 lanes (one 512-bit register) where the compile target has
AVX-512F, else 4. ``sell.forces_sell`` is compiled (and cached by Numba per CPU) for that
width; ``sell.compile_forces_sell(lanes)`` builds another width (the tests run both).
Numba checks only sell.py's time stamp for its cached forces_sell: after editing this
file, touch sell.py (or delete ab_models/__pycache__) so that the kernel is rebuilt.
"""
import llvmlite.binding as llvm
from llvmlite import ir
from numba import types
from numba.core import cgutils, config
from numba.core.errors import TypingError
from numba.extending import intrinsic

FLAGS = ("contract", "reassoc", "arcp", "nsz")  # = kernels.FASTMATH
N_CONSTANTS = 14  # (s0, rh, ss0, kh, c0..c5, h1, h2, h3, lo): see sell.forces_sell
_F64 = ir.DoubleType()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)


def host_features():
    """The CPU features Numba compiles for: NUMBA_CPU_FEATURES if set, else the host's
    (as numba.core.codegen does; NUMBA_CPU_NAME alone keeps the host's features)."""
    if config.CPU_FEATURES is not None:
        return config.CPU_FEATURES
    llvm.initialize_native_target()
    return llvm.get_host_cpu_features().flatten()


def host_lanes():
    """Lanes per SELL block for the compile target: 8 with AVX-512F, else 4."""
    return 8 if "+avx512f" in host_features().split(",") else 4


class _Vec:
    """An LLVM <lanes x double> value; + - * / build fast-math instructions, Python floats
    become splat constants."""
    __slots__ = ("kb", "v")

    def __init__(self, kb, v):
        self.kb = kb
        self.v = v

    def _op(self, name, x, y):
        return _Vec(self.kb, getattr(self.kb.b, name)(self.kb.f64(x), self.kb.f64(y), flags=FLAGS))

    def __add__(self, o):
        return self._op("fadd", self, o)

    def __radd__(self, o):
        return self._op("fadd", o, self)

    def __sub__(self, o):
        return self._op("fsub", self, o)

    def __rsub__(self, o):
        return self._op("fsub", o, self)

    def __mul__(self, o):
        return self._op("fmul", self, o)

    def __rmul__(self, o):
        return self._op("fmul", o, self)

    def __truediv__(self, o):
        return self._op("fdiv", self, o)


class _KernelBuilder:
    """IR helpers of one block_forces call: builder b, lanes n."""

    def __init__(self, builder, lanes):
        self.b = builder
        self.n = lanes
        self.vf64 = ir.VectorType(_F64, lanes)
        self.vi32 = ir.VectorType(_I32, lanes)
        self.vi64 = ir.VectorType(_I64, lanes)
        self.vptr = ir.VectorType(ir.PointerType(_F64), lanes)
        self.vbool = ir.VectorType(ir.IntType(1), lanes)
        mod = builder.module
        unary = ir.FunctionType(self.vf64, [self.vf64])
        self._sqrt = cgutils.get_or_insert_function(mod, unary, f"llvm.sqrt.v{lanes}f64")
        self._fabs = cgutils.get_or_insert_function(mod, unary, f"llvm.fabs.v{lanes}f64")
        self._gather = cgutils.get_or_insert_function(
            mod, ir.FunctionType(self.vf64, [self.vptr, _I32, self.vbool, self.vf64]),
            f"llvm.masked.gather.v{lanes}f64.v{lanes}p0f64")
        self._scatter = cgutils.get_or_insert_function(
            mod, ir.FunctionType(ir.VoidType(), [self.vf64, self.vptr, _I32, self.vbool]),
            f"llvm.masked.scatter.v{lanes}f64.v{lanes}p0f64")

    def const(self, x, vt):
        return ir.Constant(vt, [x] * self.n)

    def splat(self, x, vt):
        """Vector of lanes copies of the scalar LLVM value x."""
        v = self.b.insert_element(ir.Constant(vt, None), x, ir.Constant(_I32, 0))
        return self.b.shuffle_vector(v, ir.Constant(vt, None), self.const(0, self.vi32))

    def f64(self, x):
        """The LLVM vector of x (a _Vec, a Python number or a scalar double value)."""
        if isinstance(x, _Vec):
            return x.v
        if isinstance(x, ir.Value) and x.type == self.vf64:
            return x
        if isinstance(x, (int, float)):
            return self.const(float(x), self.vf64)
        return self.splat(x, self.vf64)

    def vec(self, x):
        return _Vec(self, self.f64(x))

    def sqrt(self, x):
        return _Vec(self, self.b.call(self._sqrt, [self.f64(x)]))

    def fabs(self, x):
        return _Vec(self, self.b.call(self._fabs, [self.f64(x)]))

    def maximum(self, x, y):
        """x where x > y, else y (Numba's max(x, y) for y not NaN)."""
        x, y = self.f64(x), self.f64(y)
        return _Vec(self, self.b.select(self.b.fcmp_ordered(">", x, y), x, y))

    def where(self, mask, x, y):
        return _Vec(self, self.b.select(mask, self.f64(x), self.f64(y)))

    def load(self, ptr, index, vt):
        """The lanes consecutive elements ptr[index:index + lanes] as a vector of type vt."""
        p = self.b.bitcast(self.b.gep(ptr, [index]), ir.PointerType(vt))
        return self.b.load(p, align=8 if vt.element == _F64 else 4)

    def addresses(self, base, row3, k):
        """Vector of &base[3 row + k] (double*), row3 = 3 row as <lanes x i64>."""
        b = self.b
        off = b.mul(b.add(row3, self.const(k, self.vi64)), self.const(8, self.vi64))
        return b.inttoptr(b.add(self.splat(b.ptrtoint(base, _I64), self.vi64), off), self.vptr)

    def gather(self, base, row3, k):
        """Vector of base[3 row + k] over the lanes' rows."""
        return _Vec(self, self.b.call(self._gather, [self.addresses(base, row3, k), ir.Constant(_I32, 8),
                                                     self.const(1, self.vbool), ir.Constant(self.vf64, None)]))

    def scatter(self, x, base, row3, k, mask):
        """base[3 row + k] = x on the lanes where mask is set."""
        self.b.call(self._scatter, [self.f64(x), self.addresses(base, row3, k), ir.Constant(_I32, 8), mask])


def _pair_sums(kb, pos, snbr, srest, e0, e1, u, x, y, z, cs):
    """IR of the entry loop e = e0, e0 + lanes, ... < e1: returns the lanes' force sums
    (fx, fy, fz) as _Vec. u <lanes x i64> the lanes' agents, x, y, z their positions,
    srest a double* (per-entry rest lengths) or None (rest length s0 = 2 r), cs the
    N_CONSTANTS scalars. Per entry the formulas of kernels.forces_nl_fast."""
    b = kb.b
    s0, rh, ss0, kh, c0, c1, c2, c3, c4, c5, h1, h2, h3, lo = [kb.vec(c) for c in cs]
    pre = b.basic_block
    head = b.function.append_basic_block("sell.entries")
    body = b.function.append_basic_block("sell.entry")
    done = b.function.append_basic_block("sell.sums")
    b.branch(head)
    b.position_at_end(head)
    e = b.phi(_I64)
    acc = [b.phi(kb.vf64) for _ in range(3)]
    e.add_incoming(e0, pre)
    for a_ in acc:
        a_.add_incoming(kb.const(0.0, kb.vf64), pre)
    b.cbranch(b.icmp_signed("<", e, e1), body, done)

    b.position_at_end(body)
    jj = kb.load(snbr, e, kb.vi32)             # j (bond) or ~j (repulsion only)
    bond = b.icmp_signed(">=", jj, kb.const(0, kb.vi32))
    j = b.zext(b.xor(jj, b.ashr(jj, kb.const(31, kb.vi32))), kb.vi64)
    j3 = b.mul(j, kb.const(3, kb.vi64))
    dx = kb.gather(pos, j3, 0) - x
    dy = kb.gather(pos, j3, 1) - y
    dz = kb.gather(pos, j3, 2) - z
    # padding (j = the lane's own agent): d > 0 and zero force; a real coincident pair gives NaN
    pad = kb.where(b.icmp_unsigned("==", j, u), 1e-300, 0.0)
    d = kb.sqrt(dx * dx + dy * dy + dz * dz + pad)
    a = kb.sqrt(rh * kb.maximum(s0 - d, 0.0))  # Hertz contact radius (mm), 0 apart
    qh = 4.0 * a - h1
    q2 = qh * qh
    l0 = s0 if srest is None else _Vec(kb, kb.load(srest, e, kb.vf64))
    st = kb.maximum(d - l0, lo) / l0           # bond strain (clamped at 0 unless compressed)
    sa = kb.fabs(st)
    p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
    tension = kb.where(bond, ss0 * p * st * q2, 0.0)
    w = (tension - kh * a * a * a * (16.0 * a * a - h2 * a + h3)) / (q2 * d)
    new = [_Vec(kb, a_) + w * dd for a_, dd in zip(acc, (dx, dy, dz))]
    e.add_incoming(b.add(e, ir.Constant(_I64, kb.n)), body)
    for a_, n_ in zip(acc, new):
        a_.add_incoming(n_.v, body)
    b.branch(head)
    b.position_at_end(done)
    return [_Vec(kb, a_) for a_ in acc]


def block_forces(lanes):
    """Numba intrinsic ``f(pf, snbr, srest, agent, of, q, m, e0, e1, cs)``: the forces (N)
    on the lanes agents agent[q:q + lanes] (int32) of one SELL block, from its entries
    snbr[e0:e1] (int32, column-major, ``sell`` module docstring), stored into of (the flat
    (3M,) view of out) for the lanes with q + lane < m. pf the flat (3M,) positions (mm);
    srest the per-entry rest lengths (float64 array, mm) or a float (unused: rest length
    cs[0] = 2 r); cs UniTuple(float64, N_CONSTANTS)."""

    @intrinsic
    def _block_forces(typingctx, pf, snbr, srest, agent, of, q, m, e0, e1, cs):
        f64 = types.Array(types.float64, 1, "C")
        i32 = types.Array(types.int32, 1, "C")
        if (pf != f64 or of != f64 or snbr != i32 or agent != i32
                or not (srest == f64 or isinstance(srest, types.Float))
                or not (isinstance(cs, types.UniTuple) and len(cs) == N_CONSTANTS)):
            raise TypingError(f"block_forces: unsupported argument types {(pf, snbr, srest, agent, of, cs)}")

        def codegen(context, builder, sig, args):
            def data(k):
                return context.make_array(sig.args[k])(context, builder, args[k]).data
            kb = _KernelBuilder(builder, lanes)
            pos, sn, ag, out = data(0), data(1), data(3), data(4)
            rest = data(2) if isinstance(sig.args[2], types.Array) else None
            qv, mv, e0v, e1v = [context.cast(builder, args[k], sig.args[k], types.int64) for k in (5, 6, 7, 8)]
            cs_ = [builder.extract_value(args[9], k) for k in range(N_CONSTANTS)]
            u = builder.zext(kb.load(ag, qv, kb.vi32), kb.vi64)
            u3 = builder.mul(u, kb.const(3, kb.vi64))
            x, y, z = [kb.gather(pos, u3, k) for k in range(3)]
            fx, fy, fz = _pair_sums(kb, pos, sn, rest, e0v, e1v, u, x, y, z, cs_)
            lane = builder.add(kb.splat(qv, kb.vi64), ir.Constant(kb.vi64, list(range(lanes))))
            live = builder.icmp_signed("<", lane, kb.splat(mv, kb.vi64))  # the last block's padding lanes
            for k, f in enumerate((fx, fy, fz)):
                kb.scatter(f, out, u3, k, live)
            return context.get_dummy_value()

        return types.void(pf, snbr, srest, agent, of, q, m, e0, e1, cs), codegen

    return _block_forces

