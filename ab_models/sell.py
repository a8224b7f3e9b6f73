"""Sliced-ELLPACK (SELL-4) copy of the neighbour list and the paper-case force kernel on it.

The CSR kernels (``kernels.forces_nl_fast``) vectorise each agent's own short loop (~12
entries): one vector iteration plus a scalar remainder per agent, with a different trip
count from agent to agent. Here the four lanes of a vector belong to four agents instead:

* agents are taken in windows of ``WINDOW`` consecutive (space-filling-curve) agents and,
  inside a window, ordered by decreasing entry count, so that the four agents of a block
  have nearly the same count (padding ~1 % on the paper's vessel) without losing locality;
* block b holds ``agent[4b:4b+4]``; its entries are stored column-major, entry k of lane l
  at ``snbr[sptr[b] + 4 k + l]``; a lane shorter than the block is padded with its own
  index (the kernel gives such an entry exactly zero force);
* a bond entry is the neighbour index j >= 0, a non-bonded (repulsion-only) entry is ~j < 0.

The kernel evaluates entry k of the four lanes side by side (LLVM packs the four lane chains
into one 4-wide vector). Each agent sums its own entries in their neighbour-list order:
its force does not depend on the thread count (bitwise), and the layout (window, padding)
changes it at round-off only (how LLVM's unrolled partial sums are combined).
``dynamics`` builds the layout with each neighbour list (on first use) and uses it for
uniform radii, one coefficient set and no volumetric term; results/bench_ab.json has the
timings against ``kernels.forces_nl_fast`` on the paper's vessel.
"""
import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from .kernels import C3PI, C27PI2, C36PI, FASTMATH, NCHUNK, _chunk_stats, uniform_pair_constants

LANES = 4      # agents per block (one 256-bit vector of float64)
WINDOW = 128   # agents sorted by entry count within windows of this many (a multiple of LANES)


@dataclass
class SellList:
    """SELL-4 layout of a neighbour list (module docstring): sptr (B+1,) int64 block
    offsets into snbr (E',) int32 (j, or ~j for a non-bonded entry); srest None or (E',)
    float64 bond rest length (mm; 1.0 on non-bonded and padding entries); agent (4B,) int32 agent
    of each lane (lanes >= M, in the last block only, repeat a real agent and are not stored)."""
    sptr: np.ndarray
    snbr: np.ndarray
    srest: object
    agent: np.ndarray
    window: int = WINDOW

    @property
    def n_entries(self):
        return int(self.sptr[-1])


@njit(cache=True, parallel=True)
def _lane_agents(deg, window):
    """Agent of every lane: within each window, agents by decreasing count (stable)."""
    m = deg.shape[0]
    nblk = (m + LANES - 1) // LANES
    agent = np.empty(nblk * LANES, np.int32)
    nwin = (m + window - 1) // window
    for w in prange(nwin):
        w0 = w * window
        w1 = min(m, w0 + window)
        o = np.argsort(-deg[w0:w1], kind="mergesort")
        for k in range(w1 - w0):
            agent[w0 + k] = w0 + o[k]
    for q in range(m, nblk * LANES):
        agent[q] = agent[m - 1]
    return agent


@njit(cache=True, parallel=True)
def _fill(ptr, nbr, bptr, brest, agent, m, sptr, snbr, srest, with_rest):
    """Write every lane's row (bonds as j, then non-bonded entries as ~j, then padding = the
    lane's own agent) into snbr and, ``with_rest``, the bonds' rest lengths into srest."""
    nblk = sptr.shape[0] - 1
    for b in prange(nblk):
        width = (sptr[b + 1] - sptr[b]) // LANES
        for lane in range(LANES):
            q = b * LANES + lane
            i = agent[q]
            n = ptr[i + 1] - ptr[i] if q < m else 0
            nb = bptr[i + 1] - bptr[i]
            for k in range(width):
                e = sptr[b] + k * LANES + lane
                if k < nb and k < n:
                    snbr[e] = nbr[ptr[i] + k]
                elif k < n:
                    snbr[e] = ~nbr[ptr[i] + k]
                else:
                    snbr[e] = i
                if with_rest:
                    srest[e] = brest[bptr[i] + k] if (k < nb and k < n) else 1.0


def sell_layout(ptr, nbr, bptr, brest=None, window=WINDOW):
    """SELL-4 copy of a tissue neighbour list (``dynamics.NeighbourList``: row i = the bonds
    of i in bond-CSR order, then its non-bonded entries). ptr (M+1,) int64, nbr (E,) int32,
    bptr (M+1,) int64 the tissue's bond CSR; brest (2K,) float64 mm its rest lengths, or
    None (no srest: the kernel's rest length is then r_i + r_j). Returns a SellList."""
    if window % LANES or window <= 0:
        raise ValueError(f"sell_layout: window must be a positive multiple of {LANES}, got {window}")
    m = ptr.shape[0] - 1
    deg = np.diff(ptr)
    agent = _lane_agents(deg, window)
    width = np.zeros(len(agent), np.int64)
    width[:m] = deg[agent[:m]]
    width = width.reshape(-1, LANES).max(axis=1)
    sptr = np.zeros(len(width) + 1, np.int64)
    np.cumsum(width * LANES, out=sptr[1:])
    with_rest = brest is not None
    snbr = np.empty(sptr[-1], np.int32)
    srest = np.empty(sptr[-1] if with_rest else 0, np.float64)
    _fill(ptr, nbr, bptr, brest if with_rest else srest, agent, m, sptr, snbr, srest, with_rest)
    return SellList(sptr, snbr, srest if with_rest else None, agent, window)


def _rest(srest, e):
    """Bond rest length of SELL entry e: srest[e] (array: rest-length mode "initial") or
    the constant srest itself (float: r_i + r_j of a uniform radius, the paper's mode).
    Compiled per argument type through the overload below (two kernel specialisations)."""
    return srest[e] if isinstance(srest, np.ndarray) else srest


@overload(_rest, inline="always")
def _rest_overload(srest, e):
    if isinstance(srest, types.Array):
        return lambda srest, e: srest[e]
    return lambda srest, e: srest


@njit(cache=True, parallel=True, fastmath=FASTMATH, error_model="numpy")
def forces_sell(pos, rad, sptr, snbr, srest, agent, window, coef, b, compress, stats, v, mobile, x0, out, part):
    """forces_nl_fast / forces_nl_fast_rest (without the volumetric term) on a SellList:
    uniform radius, one coefficient set; srest the SellList's srest (each bond's rest
    length, mode "initial") or the float 2 r (rest length r_i + r_j, the paper's mode);
    window the SellList's window.
    Forces (N) into out (M,3); with ``stats`` the integrator sums per chunk into part
    (NCHUNK,6) (``kernels.reduce_parts``), in a second pass over the chunk's agents (chunks
    are whole windows, so a chunk's blocks hold exactly the agents of a range).

    The four lanes are written out one after the other on purpose: LLVM's SLP vectoriser
    packs the four identical chains into 4-wide vector instructions. Indices are unsigned
    and positions read from the flat (3M,) view: otherwise every gather carries Numba's
    negative-index fix-up and a multiply by the runtime row stride (9 % slower). (The same lanes as
    calls of one inline="always" helper vectorise as well but take ~40 s to compile; as a
    plain helper call they stay scalar, 1.5x slower.) Per entry: j >= 0 a bond, ~j a
    repulsion-only entry (bond term masked off); Hertz repulsion once overlapping, the
    polynomial bond force (eq. 2) in tension (or in compression with ``compress``); the
    clamps give exactly zero outside their ranges, as in forces_nl_fast."""
    m = pos.shape[0]
    pf = pos.reshape(-1)  # flat (3M,): row j at 3 j, no runtime row stride in the gathers
    nblk = sptr.shape[0] - 1
    wb = window // LANES  # chunks of whole windows: chunk c owns the agents of its slots
    size = (nblk + NCHUNK * wb - 1) // (NCHUNK * wb) * wb
    s0, rh, ss0, kh, c0, c1, c2, c3, c4, c5 = uniform_pair_constants(rad, coef, b)  # rh: effective radius r/2
    h1 = C3PI * rh
    h2 = C36PI * rh
    h3 = C27PI2 * rh * rh
    lo = -1e300 if compress else 0.0
    for c in prange(NCHUNK):
        for blk in range(c * size, min(nblk, (c + 1) * size)):
            q = blk * LANES
            i0 = agent[q]
            i1 = agent[q + 1]
            i2 = agent[q + 2]
            i3 = agent[q + 3]
            u0, u1, u2, u3 = np.uint64(i0), np.uint64(i1), np.uint64(i2), np.uint64(i3)
            x0_, y0_, z0_ = pos[i0, 0], pos[i0, 1], pos[i0, 2]
            x1_, y1_, z1_ = pos[i1, 0], pos[i1, 1], pos[i1, 2]
            x2_, y2_, z2_ = pos[i2, 0], pos[i2, 1], pos[i2, 2]
            x3_, y3_, z3_ = pos[i3, 0], pos[i3, 1], pos[i3, 2]
            fx0 = fy0 = fz0 = fx1 = fy1 = fz1 = fx2 = fy2 = fz2 = fx3 = fy3 = fz3 = 0.0
            for e in range(sptr[blk], sptr[blk + 1], LANES):
                # lane 0: entry e of agent i0
                jj = snbr[np.uint64(e)]  # unsigned indices: no negative-index wraparound code
                j = np.uint64(jj ^ (jj >> 31))
                bond = 1.0 if jj >= 0 else 0.0
                l0 = _rest(srest, e)
                dx = pf[3 * j] - x0_
                dy = pf[3 * j + 1] - y0_
                dz = pf[3 * j + 2] - z0_
                # padding (j = i0): d > 0 and force 0; a real coincident pair still gives NaN (blow-up check)
                d = math.sqrt(dx * dx + dy * dy + dz * dz + (1e-300 if j == u0 else 0.0))
                a = math.sqrt(rh * max(s0 - d, 0.0))
                qh = 4.0 * a - h1
                q2 = qh * qh
                st = max(d - l0, lo) / l0
                sa = abs(st)
                p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
                w = (bond * ss0 * p * st * q2 - kh * a * a * a * (16.0 * a * a - h2 * a + h3)) / (q2 * d)
                fx0 += w * dx
                fy0 += w * dy
                fz0 += w * dz
                # lane 1
                jj = snbr[np.uint64(e + 1)]
                j = np.uint64(jj ^ (jj >> 31))
                bond = 1.0 if jj >= 0 else 0.0
                l0 = _rest(srest, e + 1)
                dx = pf[3 * j] - x1_
                dy = pf[3 * j + 1] - y1_
                dz = pf[3 * j + 2] - z1_
                d = math.sqrt(dx * dx + dy * dy + dz * dz + (1e-300 if j == u1 else 0.0))
                a = math.sqrt(rh * max(s0 - d, 0.0))
                qh = 4.0 * a - h1
                q2 = qh * qh
                st = max(d - l0, lo) / l0
                sa = abs(st)
                p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
                w = (bond * ss0 * p * st * q2 - kh * a * a * a * (16.0 * a * a - h2 * a + h3)) / (q2 * d)
                fx1 += w * dx
                fy1 += w * dy
                fz1 += w * dz
                # lane 2
                jj = snbr[np.uint64(e + 2)]
                j = np.uint64(jj ^ (jj >> 31))
                bond = 1.0 if jj >= 0 else 0.0
                l0 = _rest(srest, e + 2)
                dx = pf[3 * j] - x2_
                dy = pf[3 * j + 1] - y2_
                dz = pf[3 * j + 2] - z2_
                d = math.sqrt(dx * dx + dy * dy + dz * dz + (1e-300 if j == u2 else 0.0))
                a = math.sqrt(rh * max(s0 - d, 0.0))
                qh = 4.0 * a - h1
                q2 = qh * qh
                st = max(d - l0, lo) / l0
                sa = abs(st)
                p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
                w = (bond * ss0 * p * st * q2 - kh * a * a * a * (16.0 * a * a - h2 * a + h3)) / (q2 * d)
                fx2 += w * dx
                fy2 += w * dy
                fz2 += w * dz
                # lane 3
                jj = snbr[np.uint64(e + 3)]
                j = np.uint64(jj ^ (jj >> 31))
                bond = 1.0 if jj >= 0 else 0.0
                l0 = _rest(srest, e + 3)
                dx = pf[3 * j] - x3_
                dy = pf[3 * j + 1] - y3_
                dz = pf[3 * j + 2] - z3_
                d = math.sqrt(dx * dx + dy * dy + dz * dz + (1e-300 if j == u3 else 0.0))
                a = math.sqrt(rh * max(s0 - d, 0.0))
                qh = 4.0 * a - h1
                q2 = qh * qh
                st = max(d - l0, lo) / l0
                sa = abs(st)
                p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
                w = (bond * ss0 * p * st * q2 - kh * a * a * a * (16.0 * a * a - h2 * a + h3)) / (q2 * d)
                fx3 += w * dx
                fy3 += w * dy
                fz3 += w * dz
            out[i0, 0] = fx0
            out[i0, 1] = fy0
            out[i0, 2] = fz0
            if q + 1 < m:  # padding lanes (last block only) repeat a real agent: not stored
                out[i1, 0] = fx1
                out[i1, 1] = fy1
                out[i1, 2] = fz1
            if q + 2 < m:
                out[i2, 0] = fx2
                out[i2, 1] = fy2
                out[i2, 2] = fz2
            if q + 3 < m:
                out[i3, 0] = fx3
                out[i3, 1] = fy3
                out[i3, 2] = fz3
        if stats:
            _chunk_stats(min(m, c * size * LANES), min(m, (c + 1) * size * LANES), pos, v, mobile, x0, out, part, c)
