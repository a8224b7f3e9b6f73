"""The SELL block loops of ``sell.forces_sell`` and ``sell.volumetric_terms_sell`` written
as explicit vector LLVM IR.

LLVM's own vectorisers do not find the layout's natural vector: the lanes of a block are
LANES different agents, and entry k of all of them is one vector. Left to itself LLVM
vectorises each agent's entry loop (4 entries at a time, the lanes as separate chains, a
scalar remainder per block). Here Numba intrinsics emit the loop over a block's entries
with every quantity a <lanes x double> vector (``_entry_loop``: one vector load of the
entries' neighbour indices per entry row) and end with masked scatters of the lanes'
results:

* ``block_forces(lanes)``: the pair force (three gathers of the neighbours' positions per
  row; with the volumetric term also their reference positions and Q_j);
* ``block_volumetric_terms(lanes)``: ``volumetric._terms`` (the lanes' bond moments, then
  the 3x3 algebra per lane, all lanes at once).

The physics is written with the small operator wrapper ``_Vec`` below so that it reads
like the Numba kernels (``kernels._hertz``, ``kernels.bond_force``, ``volumetric._terms``);
the formulas are the same, Hertz with the prefactor 8 B / (3 R) folded into a constant. Floating-point flags are the kernels' own
(``kernels.FASTMATH``: contract, reassoc, arcp, nsz; no nnan/ninf, so NaN and infinity
propagate to the blow-up check). Each lane sums its own entries in order, so an agent's
result does not depend on the block it sits in, the window or the thread count (bitwise).

``host_lanes()`` gives 8 lanes (one 512-bit register) where the compile target has
AVX-512F, else 4. ``sell`` compiles its kernels for that width (Numba's disk cache, keyed
on the text of this file too: ``jit.cached_njit``); ``sell.compile_sell_kernels(lanes)``
builds another width (the tests run both).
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


def _binary(op, reflected=False):
    """A _Vec operator: the llvmlite builder's op (fadd, ...) on (self, other), or on
    (other, self) for the reflected form (2.0 * v)."""
    if reflected:
        return lambda self, o: self._op(op, o, self)
    return lambda self, o: self._op(op, self, o)


class _Vec:
    """An LLVM <lanes x double> value; + - * / build fast-math instructions, Python floats
    become splat constants."""
    __slots__ = ("kb", "v")

    def __init__(self, kb, v):
        self.kb = kb
        self.v = v

    def _op(self, name, x, y):
        return _Vec(self.kb, getattr(self.kb.b, name)(self.kb.f64(x), self.kb.f64(y), flags=FLAGS))

    __add__, __radd__ = _binary("fadd"), _binary("fadd", reflected=True)
    __sub__, __rsub__ = _binary("fsub"), _binary("fsub", reflected=True)
    __mul__, __rmul__ = _binary("fmul"), _binary("fmul", reflected=True)
    __truediv__, __rtruediv__ = _binary("fdiv"), _binary("fdiv", reflected=True)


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
        """Vector of &base[row3 + k] (double*), row3 <lanes x i64> (3 row for an (M,3) array)."""
        b = self.b
        off = b.mul(b.add(row3, self.const(k, self.vi64)), self.const(8, self.vi64))
        return b.inttoptr(b.add(self.splat(b.ptrtoint(base, _I64), self.vi64), off), self.vptr)

    def gather(self, base, row3, k):
        """Vector of base[row3 + k] over the lanes (row3 = stride x row)."""
        return _Vec(self, self.b.call(self._gather, [self.addresses(base, row3, k), ir.Constant(_I32, 8),
                                                     self.const(1, self.vbool), ir.Constant(self.vf64, None)]))

    def live_lanes(self, q, m):
        """<lanes x i1>: lane l holds a real agent (q + l < m; the last block's padding lanes do not)."""
        b = self.b
        lane = b.add(self.splat(q, self.vi64), ir.Constant(self.vi64, list(range(self.n))))
        return b.icmp_signed("<", lane, self.splat(m, self.vi64))

    def scatter(self, x, base, row3, k, mask):
        """base[3 row + k] = x on the lanes where mask is set."""
        self.b.call(self._scatter, [self.f64(x), self.addresses(base, row3, k), ir.Constant(_I32, 8), mask])


def _entry_loop(kb, snbr, e0, e1, n_sums, body):
    """IR of the loop over a block's entry rows e = e0, e0 + lanes, ... < e1 with n_sums
    <lanes x double> running sums (starting at 0). body(e, j, bond, sums) gets the row's
    neighbours j (<lanes x i64>; the lane's own agent on padding), the bond mask
    (<lanes x i1>: false on repulsion-only entries) and the sums as _Vec, and returns the
    new sums. Returns the final sums (_Vec)."""
    b = kb.b
    pre = b.basic_block
    head = b.function.append_basic_block("sell.entries")
    loop = b.function.append_basic_block("sell.entry")
    done = b.function.append_basic_block("sell.sums")
    b.branch(head)
    b.position_at_end(head)
    e = b.phi(_I64)
    acc = [b.phi(kb.vf64) for _ in range(n_sums)]
    e.add_incoming(e0, pre)
    for a_ in acc:
        a_.add_incoming(kb.const(0.0, kb.vf64), pre)
    b.cbranch(b.icmp_signed("<", e, e1), loop, done)
    b.position_at_end(loop)
    jj = kb.load(snbr, e, kb.vi32)             # j (bond) or ~j (repulsion only)
    bond = b.icmp_signed(">=", jj, kb.const(0, kb.vi32))
    j = b.zext(b.xor(jj, b.ashr(jj, kb.const(31, kb.vi32))), kb.vi64)
    new = body(e, j, bond, [_Vec(kb, a_) for a_ in acc])
    e.add_incoming(b.add(e, ir.Constant(_I64, kb.n)), b.basic_block)
    for a_, n_ in zip(acc, new):
        a_.add_incoming(kb.f64(n_), b.basic_block)
    b.branch(head)
    b.position_at_end(done)
    return [_Vec(kb, a_) for a_ in acc]


def _pair_sums(kb, pos, snbr, srest, e0, e1, u, x, y, z, cs, vol=None):
    """IR of the entry loop: returns the lanes' force sums (fx, fy, fz) as _Vec. u
    <lanes x i64> the lanes' agents, x, y, z their positions, srest a double* (per-entry
    rest lengths) or None (rest length s0 = 2 r), cs the N_CONSTANTS scalars. Per entry the
    formulas of kernels._hertz and kernels.bond_force. vol None or (ref, q, (X, Y, Z), (q0..q8)): the
    volumetric term (Q_i + Q_j) D_ij on bond entries (kernels._volumetric_pair), ref (M,3)
    and q (M,10) as double*, the lanes' own values."""
    b = kb.b
    s0, rh, ss0, kh, c0, c1, c2, c3, c4, c5, h1, h2, h3, lo = [kb.vec(c) for c in cs]

    def entry(e, j, bond, sums):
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
        new = [f + w * dd for f, dd in zip(sums, (dx, dy, dz))]
        if vol is not None:
            ref, q, own_ref, own_q = vol
            ex, ey, ez = [kb.gather(ref, j3, k) - own_ref[k] for k in range(3)]
            qj = [kb.gather(q, b.mul(j, kb.const(10, kb.vi64)), k) for k in range(9)]
            for r in range(3):
                t = ((own_q[3 * r] + qj[3 * r]) * ex + (own_q[3 * r + 1] + qj[3 * r + 1]) * ey
                     + (own_q[3 * r + 2] + qj[3 * r + 2]) * ez)
                new[r] = new[r] + kb.where(bond, t, 0.0)
        return new

    return _entry_loop(kb, snbr, e0, e1, 3, entry)


def _cofactors(m):
    """Cofactor matrix (row-major 9-list) of the 3x3 matrix m (row-major 9 values or _Vec):
    det(m) m^-T (volumetric._cofactors)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    return [m11 * m22 - m12 * m21, m12 * m20 - m10 * m22, m10 * m21 - m11 * m20,
            m02 * m21 - m01 * m22, m00 * m22 - m02 * m20, m01 * m20 - m00 * m21,
            m01 * m12 - m02 * m11, m02 * m10 - m00 * m12, m00 * m11 - m01 * m10]


def _volumetric_rows(kb, pos, ref, snbr, e0, e1, u3, kv, span_min):
    """IR of ``volumetric._terms`` for the lanes: the 10 values [Q_i (9), K V (J_i - 1) J_i]
    (_Vec) from the bond entries of the block (zero with fewer than 3 bonds or a poor span)."""
    b = kb.b
    x, y, z = [kb.gather(pos, u3, k) for k in range(3)]
    rx0, ry0, rz0 = [kb.gather(ref, u3, k) for k in range(3)]

    def entry(e, j, bond, sums):
        j3 = b.mul(j, kb.const(3, kb.vi64))
        dx, dy, dz = [kb.where(bond, kb.gather(ref, j3, k) - r0, 0.0) for k, r0 in enumerate((rx0, ry0, rz0))]
        rx, ry, rz = [kb.gather(pos, j3, k) - p0 for k, p0 in enumerate((x, y, z))]
        terms = [rx * dx, rx * dy, rx * dz, ry * dx, ry * dy, ry * dz, rz * dx, rz * dy, rz * dz,
                 dx * dx, dx * dy, dx * dz, dy * dy, dy * dz, dz * dz]
        return [s_ + t for s_, t in zip(sums, terms)] + [sums[15] + kb.where(bond, 1.0, 0.0)]

    s = _entry_loop(kb, snbr, e0, e1, 16, entry)
    a_ = s[:9]
    b00, b01, b02, b11, b12, b22 = s[9:15]
    c00, c01, c02, _, c11, c12, _, _, c22 = _cofactors([b00, b01, b02, b01, b11, b12, b02, b12, b22])
    detb = b00 * c00 + b01 * c01 + b02 * c02
    trb = (b00 + b11 + b22) / 3.0
    ok = b.and_(b.fcmp_ordered(">", detb.v, (span_min * trb * trb * trb).v),
                b.fcmp_ordered(">=", s[15].v, kb.f64(3.0)))
    ib = 1.0 / detb
    inv = [c00 * ib, c01 * ib, c02 * ib, c01 * ib, c11 * ib, c12 * ib, c02 * ib, c12 * ib, c22 * ib]

    def times_inv(m):  # m B^-1 (B^-1 symmetric)
        return [m[3 * r] * inv[c] + m[3 * r + 1] * inv[3 + c] + m[3 * r + 2] * inv[6 + c] for r in range(3)
                for c in range(3)]
    f = times_inv(a_)
    g = _cofactors(f)
    jac = f[0] * g[0] + f[1] * g[1] + f[2] * g[2]
    sc = kv * (jac - 1.0)                          # P = sc cof(F)
    vals = [sc * t for t in times_inv(g)] + [sc * jac]
    return [kb.where(ok, t, 0.0) for t in vals]


_F64_2D = types.Array(types.float64, 2, "C")
_I32_1D = types.Array(types.int32, 1, "C")


def _data(context, builder, sig, args, k):
    """The data pointer of array argument k of an intrinsic call."""
    return context.make_array(sig.args[k])(context, builder, args[k]).data


def _is_none(t):
    return isinstance(t, (types.NoneType, types.Omitted))


def block_forces(lanes):
    """Numba intrinsic ``f(pos, snbr, srest, agent, out, q, m, e0, e1, cs, ref, vterms)``:
    the forces (N) on the lanes agents agent[q:q + lanes] (int32) of one SELL block, from its
    entries snbr[e0:e1] (int32, column-major, ``sell`` module docstring), stored into out
    (M,3) for the lanes with q + lane < m. pos (M,3) positions (mm); srest the per-entry
    rest lengths (float64 array, mm) or a float (unused: rest length cs[0] = 2 r); cs
    UniTuple(float64, N_CONSTANTS); ref (M,3) reference positions (mm) and vterms (M,10)
    ``volumetric.agent_terms`` add the volumetric term (Q_i + Q_j) D_ij on bond entries, or
    both None (no term: compiled without it). 2D arrays C-contiguous."""

    @intrinsic
    def _block_forces(typingctx, pos, snbr, srest, agent, out, q, m, e0, e1, cs, ref, vterms):
        vol_ok = (_is_none(ref) and _is_none(vterms)) or (ref == _F64_2D and vterms == _F64_2D)
        if (pos != _F64_2D or out != _F64_2D or snbr != _I32_1D or agent != _I32_1D or not vol_ok
                or not (srest == types.Array(types.float64, 1, "C") or isinstance(srest, types.Float))
                or not (isinstance(cs, types.UniTuple) and len(cs) == N_CONSTANTS)):
            raise TypingError(f"block_forces: unsupported argument types {(pos, snbr, srest, agent, out, cs, ref, vterms)}")

        def codegen(context, builder, sig, args):
            def data(k):
                return _data(context, builder, sig, args, k)
            kb = _KernelBuilder(builder, lanes)
            pf, sn, ag, of = data(0), data(1), data(3), data(4)
            rest = data(2) if isinstance(sig.args[2], types.Array) else None
            qv, mv, e0v, e1v = [context.cast(builder, args[k], sig.args[k], types.int64) for k in (5, 6, 7, 8)]
            cs_ = [builder.extract_value(args[9], k) for k in range(N_CONSTANTS)]
            u = builder.zext(kb.load(ag, qv, kb.vi32), kb.vi64)
            u3 = builder.mul(u, kb.const(3, kb.vi64))
            x, y, z = [kb.gather(pf, u3, k) for k in range(3)]
            vterm = None
            if not _is_none(sig.args[10]):
                rf, qf = data(10), data(11)
                u10 = builder.mul(u, kb.const(10, kb.vi64))
                vterm = (rf, qf, [kb.gather(rf, u3, k) for k in range(3)], [kb.gather(qf, u10, k) for k in range(9)])
            fx, fy, fz = _pair_sums(kb, pf, sn, rest, e0v, e1v, u, x, y, z, cs_, vterm)
            live = kb.live_lanes(qv, mv)
            for k, f in enumerate((fx, fy, fz)):
                kb.scatter(f, of, u3, k, live)
            return context.get_dummy_value()

        return types.void(pos, snbr, srest, agent, out, q, m, e0, e1, cs, ref, vterms), codegen

    return _block_forces


def block_volumetric_terms(lanes):
    """Numba intrinsic ``f(pos, ref, snbr, agent, out, q, m, e0, e1, kv, span_min)``: the
    rows [Q_i (9), K V (J_i - 1) J_i] of ``volumetric.agent_terms`` (images aside) for the
    lanes agents agent[q:q + lanes] of one SELL block, from its bond entries, into out
    (M,10) for the lanes with q + lane < m. pos, ref (M,3) positions and reference
    positions (mm); kv = K V (N mm); span_min ``volumetric.SPAN_MIN``."""

    @intrinsic
    def _block_terms(typingctx, pos, ref, snbr, agent, out, q, m, e0, e1, kv, span_min):
        if pos != _F64_2D or ref != _F64_2D or out != _F64_2D or snbr != _I32_1D or agent != _I32_1D:
            raise TypingError(f"block_volumetric_terms: unsupported argument types {(pos, ref, snbr, agent, out)}")

        def codegen(context, builder, sig, args):
            def data(k):
                return _data(context, builder, sig, args, k)
            kb = _KernelBuilder(builder, lanes)
            qv, mv, e0v, e1v = [context.cast(builder, args[k], sig.args[k], types.int64) for k in (5, 6, 7, 8)]
            kv_, smin = [context.cast(builder, args[k], sig.args[k], types.float64) for k in (9, 10)]
            u = builder.zext(kb.load(data(3), qv, kb.vi32), kb.vi64)
            u3 = builder.mul(u, kb.const(3, kb.vi64))
            vals = _volumetric_rows(kb, data(0), data(1), data(2), e0v, e1v, u3, kv_, smin)
            live = kb.live_lanes(qv, mv)
            u10 = builder.mul(u, kb.const(10, kb.vi64))
            for k, val in enumerate(vals):
                kb.scatter(val, data(4), u10, k, live)
            return context.get_dummy_value()

        return types.void(pos, ref, snbr, agent, out, q, m, e0, e1, kv, span_min), codegen

    return _block_terms
