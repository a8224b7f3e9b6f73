"""Sliced-ELLPACK (SELL-C) copy of the neighbour list and the paper-case force kernel on it.

A CSR kernel can vectorise only each agent's own short loop (~12 entries): one vector
iteration plus a scalar remainder per agent, with a different trip count from agent to
agent. Here the lanes of a vector belong to LANES agents instead (C = LANES: 8 with
AVX-512, else 4; ``sell_ir.host_lanes``):

* agents are taken in windows of ``WINDOW`` consecutive (space-filling-curve) agents and,
  inside a window, ordered by decreasing entry count, so that the agents of a block have
  nearly the same count (padding 1-2 % on the paper's vessel) without losing locality;
* block b holds ``agent[C b:C b + C]``; its entries are stored column-major, entry k of lane l
  at ``snbr[sptr[b] + C k + l]``; a lane shorter than the block is padded with its own
  index (the kernel gives such an entry exactly zero force);
* a bond entry is the neighbour index j >= 0, a non-bonded (repulsion-only) entry is ~j < 0.

The kernels' loops over a block's entries are explicit vector IR (``sell_ir``): entry k of
the C lanes is one vector. Each agent sums its own entries in their neighbour-list order,
so its force does not depend on the thread count, the window or its block (bitwise).
``forces.evaluate_forces`` uses it for uniform radii and one coefficient set, with or
without the volumetric term (whose per-agent terms ``volumetric_terms_sell`` computes from
the rows' bond entries); ``nlist.NeighbourList.sell_list`` builds the layout with each
neighbour list (on first use). The two kernels are cached by ``jit.cached_njit``, keyed on
the source of this file, ``sell_ir`` and ``kernels``.
"""
import functools
import types as pytypes
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from . import kernels, sell_ir
from .jit import cached_njit
from .kernels import C3PI, C27PI2, C36PI, FASTMATH, NCHUNK, _chunk_stats

LANES = sell_ir.host_lanes()  # agents per block: one vector register of float64
WINDOW = 128   # agents sorted by entry count within windows of this many (a multiple of the lanes)


@dataclass
class SellList:
    """SELL-C layout of a neighbour list (module docstring), C = lanes: sptr (B+1,) int64
    block offsets into snbr (E',) int32 (j, or ~j for a non-bonded entry); srest None or (E',)
    float64 bond rest length (mm; 1.0 on non-bonded and padding entries); agent (C B,) int32
    agent of each lane (lanes >= M, in the last block only, repeat a real agent and are not
    stored)."""
    sptr: np.ndarray
    snbr: np.ndarray
    srest: object
    agent: np.ndarray
    window: int = WINDOW
    lanes: int = LANES

    @property
    def n_entries(self):
        return int(self.sptr[-1])


@njit(cache=True, parallel=True)
def _lane_agents(ptr, window, lanes):
    """Agent of every lane: within each window, agents by decreasing entry count
    ptr[i+1] - ptr[i], ties in agent order (a stable counting sort per window)."""
    m = ptr.shape[0] - 1
    nblk = (m + lanes - 1) // lanes
    agent = np.empty(nblk * lanes, np.int32)
    nwin = (m + window - 1) // window
    for w in prange(nwin):
        w0 = w * window
        w1 = min(m, w0 + window)
        lo = ptr[w0 + 1] - ptr[w0]
        hi = lo
        for i in range(w0, w1):
            d = ptr[i + 1] - ptr[i]
            lo = min(lo, d)
            hi = max(hi, d)
        slot = np.zeros(hi - lo + 2, np.int64)  # slot[hi - d + 1]: agents of count d; prefix sums: first slot
        for i in range(w0, w1):
            slot[hi - (ptr[i + 1] - ptr[i]) + 1] += 1
        for k in range(1, slot.shape[0]):
            slot[k] += slot[k - 1]
        for i in range(w0, w1):
            key = hi - (ptr[i + 1] - ptr[i])
            agent[w0 + slot[key]] = i
            slot[key] += 1
    for q in range(m, nblk * lanes):
        agent[q] = agent[m - 1]
    return agent


@njit(cache=True)
def _block_offsets(ptr, agent, lanes):
    """sptr (B+1,): block b holds lanes x (largest entry count of its lanes) entries."""
    m = ptr.shape[0] - 1
    nblk = agent.shape[0] // lanes
    sptr = np.zeros(nblk + 1, np.int64)
    for b in range(nblk):
        width = 0
        for q in range(b * lanes, min(m, (b + 1) * lanes)):
            i = agent[q]
            width = max(width, ptr[i + 1] - ptr[i])
        sptr[b + 1] = sptr[b] + width * lanes
    return sptr


@njit(cache=True, parallel=True)
def _fill(ptr, nbr, bptr, brest, agent, m, lanes, sptr, snbr, srest, with_rest):
    """Write every lane's row (bonds as j, then non-bonded entries as ~j, then padding = the
    lane's own agent) into snbr and, ``with_rest``, the bonds' rest lengths into srest."""
    nblk = sptr.shape[0] - 1
    for b in prange(nblk):
        width = (sptr[b + 1] - sptr[b]) // lanes
        for lane in range(lanes):
            q = b * lanes + lane
            i = agent[q]
            n = ptr[i + 1] - ptr[i] if q < m else 0
            nb = bptr[i + 1] - bptr[i]
            for k in range(width):
                e = sptr[b] + k * lanes + lane
                if k < nb and k < n:
                    snbr[e] = nbr[ptr[i] + k]
                elif k < n:
                    snbr[e] = ~nbr[ptr[i] + k]
                else:
                    snbr[e] = i
                if with_rest:
                    srest[e] = brest[bptr[i] + k] if (k < nb and k < n) else 1.0


def sell_layout(ptr, nbr, bptr, brest=None, window=WINDOW, lanes=LANES):
    """SELL-``lanes`` copy of a tissue neighbour list (``nlist.NeighbourList``: row i =
    the bonds of i in bond-CSR order, then its non-bonded entries). ptr (M+1,) int64, nbr
    (E,) int32, bptr (M+1,) int64 the tissue's bond CSR; brest (2K,) float64 mm its rest
    lengths, or None (no srest: the kernel's rest length is then r_i + r_j). Returns a SellList."""
    if lanes not in (4, 8):
        raise ValueError(f"sell_layout: lanes must be 4 or 8, got {lanes}")
    if window % lanes or window <= 0:
        raise ValueError(f"sell_layout: window must be a positive multiple of {lanes}, got {window}")
    m = ptr.shape[0] - 1
    agent = _lane_agents(ptr, window, lanes)
    sptr = _block_offsets(ptr, agent, lanes)
    with_rest = brest is not None
    snbr = np.empty(sptr[-1], np.int32)
    srest = np.empty(sptr[-1] if with_rest else 0, np.float64)
    _fill(ptr, nbr, bptr, brest if with_rest else srest, agent, m, lanes, sptr, snbr, srest, with_rest)
    return SellList(sptr, snbr, srest if with_rest else None, agent, window, lanes)


@njit(cache=True, inline="always")
def uniform_pair_constants(rad, coef, b):
    """Constants of the uniform-radius kernel: (s0 = 2 r, effective radius r/2, s0^2,
    Hertz prefactor 8 B / (3 r/2), c_1..c_6 of coefficient row 0), from rad[0] (mm), coef
    (P,6) MPa and B MPa."""
    r0 = rad[0]
    s0 = 2.0 * r0
    reff0 = 0.5 * r0
    return (s0, reff0, s0 * s0, 8.0 * b / (3.0 * reff0), coef[0, 0], coef[0, 1], coef[0, 2], coef[0, 3],
            coef[0, 4], coef[0, 5])


_block_forces = sell_ir.block_forces(LANES)
_block_terms = sell_ir.block_volumetric_terms(LANES)


@njit(cache=True)
def _blocks_per_chunk(nblk, window, lanes):
    """Blocks per chunk of the NCHUNK chunks: whole windows, so that chunk c's blocks hold
    exactly the agents of a contiguous range."""
    wb = window // lanes
    return (nblk + NCHUNK * wb - 1) // (NCHUNK * wb) * wb


def _forces_sell(pos, rad, sptr, snbr, srest, agent, window, lanes, coef, b, compress, stats, v, mobile, x0, q,
                 ref, out, part):
    """Pair forces (paper eqs. 1 and 2) on a SellList: uniform radius, one coefficient
    set; srest the SellList's srest (each bond's rest length, mode "initial") or the float
    2 r (rest length r_i + r_j, the paper's mode); window and lanes the SellList's (lanes
    must be the kernel's LANES); q (M,10) ``volumetric.agent_terms`` and ref (M,3) the
    reference positions (mm) for the volumetric term, or both None (without it; a
    specialisation of its own). Forces (N) into out (M,3); with ``stats`` the integrator
    sums per chunk into part (NCHUNK,6) (``kernels.reduce_parts``), in a second pass over
    the chunk's agents. Per entry (``sell_ir._pair_sums``): j >= 0 a bond, ~j a
    repulsion-only entry (bond term masked off); Hertz repulsion once overlapping, the
    polynomial bond force (eq. 2) in tension (or in compression with ``compress``); the
    clamps give exactly zero outside their ranges. 2D arrays C-contiguous."""
    if lanes != LANES:
        raise ValueError("forces_sell: the layout's lane count differs from the kernel's")
    m = pos.shape[0]
    nblk = sptr.shape[0] - 1
    size = _blocks_per_chunk(nblk, window, LANES)
    s0, rh, ss0, kh, c0, c1, c2, c3, c4, c5 = uniform_pair_constants(rad, coef, b)  # rh: effective radius r/2
    lo = -1e300 if compress else 0.0
    cs = (s0, rh, ss0, kh, c0, c1, c2, c3, c4, c5, C3PI * rh, C36PI * rh, C27PI2 * rh * rh, lo)
    for c in prange(NCHUNK):
        for blk in range(c * size, min(nblk, (c + 1) * size)):
            _block_forces(pos, snbr, srest, agent, out, blk * LANES, m, sptr[blk], sptr[blk + 1], cs, ref, q)
        if stats:
            _chunk_stats(min(m, c * size * LANES), min(m, (c + 1) * size * LANES), pos, v, mobile, x0, out, part, c)


def _volumetric_terms_sell(pos, ref, sptr, snbr, agent, lanes, kv, span_min, out):
    """``volumetric.agent_terms`` without the images' step, on a SellList (its bond entries:
    each row's bonds in bond-CSR order): out (M,10); kv = K V (N mm), span_min
    ``volumetric.SPAN_MIN``."""
    if lanes != LANES:
        raise ValueError("volumetric_terms_sell: the layout's lane count differs from the kernel's")
    m = pos.shape[0]
    nblk = sptr.shape[0] - 1
    for blk in prange(nblk):
        _block_terms(pos, ref, snbr, agent, out, blk * LANES, m, sptr[blk], sptr[blk + 1], kv, span_min)


_KERNEL_OPTIONS = dict(parallel=True, fastmath=FASTMATH, error_model="numpy")
forces_sell = cached_njit(_forces_sell, (sell_ir, kernels), **_KERNEL_OPTIONS)
volumetric_terms_sell = cached_njit(_volumetric_terms_sell, (sell_ir, kernels), **_KERNEL_OPTIONS)


@functools.lru_cache(maxsize=None)
def compile_sell_kernels(lanes):
    """(forces_sell, volumetric_terms_sell) for SELL-``lanes`` layouts (4 or 8), compiled on
    first call (kept for the process, not in Numba's disk cache): the lane width the host
    does not use (tests run both)."""
    if lanes == LANES:
        return forces_sell, volumetric_terms_sell
    g = dict(globals(), LANES=lanes, _block_forces=sell_ir.block_forces(lanes),
             _block_terms=sell_ir.block_volumetric_terms(lanes))
    return tuple(njit(**_KERNEL_OPTIONS)(pytypes.FunctionType(f.__code__, g, f"{f.__name__}_{lanes}"))
                 for f in (_forces_sell, _volumetric_terms_sell))
