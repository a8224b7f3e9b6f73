"""Numba kernels of Bridson's Poisson-disc sampling in 3D.

Background grid of cubic cells of size h = d/sqrt(3) (at most one point per cell; grid
value = global point index or -1). A region is a range [c0, c1) of grid slabs along axis 0;
inside it Bridson's algorithm runs from every still-empty allowed cell in scan order
(a sweep, which also restarts the algorithm in disconnected parts of the domain): pick a
random active point, try k candidates uniformly in the shell [d, 2d] around it, accept
every candidate that keeps distance >= d to all points, then retire the active point.

Parallel domain decomposition: slabs of >= 8 cells along axis 0; even slabs are seeded
concurrently first (they are >= 8 cells = 4.6 d apart, so they never read each other's
cells), then odd slabs, which see the final points of their even neighbours. Each slab has
its own random stream (splitmix64 of seed and slab index), so the result is deterministic
and independent of the thread count.
"""
import math

import numpy as np
from numba import njit, prange

_GOLD = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True)
def _next(state):
    """splitmix64 step on state[0]; returns a uniform float64 in [0, 1)."""
    state[0] = state[0] + _GOLD
    z = state[0]
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _stream(seed, index):
    """An independent splitmix64 state for (seed, index)."""
    st = np.empty(1, np.uint64)
    st[0] = np.uint64(seed) * _M2 + np.uint64(index + 1) * _GOLD
    for _ in range(4):
        _next(st)
    return st


@njit(cache=True)
def _linear_offsets(offs, dims):
    """Linear index offsets of the cell offsets ``offs`` in a grid of (padded) ``dims``."""
    lin = np.empty(offs.shape[0], np.int64)
    for t in range(offs.shape[0]):
        lin[t] = (offs[t, 0] * dims[1] + offs[t, 1]) * dims[2] + offs[t, 2]
    return lin


def neighbour_offsets():
    """Cell offsets within +-2 whose cells can hold a point closer than d = h sqrt(3),
    sorted by their minimal distance (nearest cells first: early rejection)."""
    o = np.array([(i, j, k) for i in range(-2, 3) for j in range(-2, 3) for k in range(-2, 3)
                  if not (i == 0 and j == 0 and k == 0)], np.int64)
    gap = np.maximum(np.abs(o) - 1, 0)
    dmin2 = (gap ** 2).sum(axis=1)
    keep = dmin2 < 3
    o, dmin2 = o[keep], dmin2[keep]
    return np.ascontiguousarray(o[np.lexsort((np.abs(o).sum(axis=1), dmin2))])


@njit(cache=True)
def _valid(q0, q1, q2, lower, upper, h, dims, c0, c1, mask, bshift, grid, pts, lin, d2):
    """Cell index of candidate q if it may be accepted in slab range [c0, c1), else -1.
    The grid has a padding of 2 empty cells on every side (no bounds checks needed for
    the neighbour offsets ``lin``); ``lower`` is the corner of the unpadded grid."""
    if q0 < lower[0] or q1 < lower[1] or q2 < lower[2] or q0 > upper[0] or q1 > upper[1] or q2 > upper[2]:
        return -1
    cx = int((q0 - lower[0]) / h)
    cy = int((q1 - lower[1]) / h)
    cz = int((q2 - lower[2]) / h)
    ny, nz = dims[1], dims[2]
    if cx < c0 or cx >= c1 or cy >= ny - 4 or cz >= nz - 4:
        return -1
    if mask[cx >> bshift, cy >> bshift, cz >> bshift] == 0:
        return -1
    c = ((cx + 2) * ny + cy + 2) * nz + cz + 2
    if grid[c] >= 0:
        return -1
    for t in range(lin.shape[0]):
        g = grid[c + lin[t]]
        if g >= 0:
            dx = pts[g, 0] - q0
            dy = pts[g, 1] - q1
            dz = pts[g, 2] - q2
            if dx * dx + dy * dy + dz * dz < d2:
                return -1
    return c


@njit(cache=True, inline="always")
def _store(pts, grid, active, slot, c, i, q0, q1, q2):
    """Accept point i = (q0, q1, q2) (mm): into pts, its grid cell c and active[slot]."""
    pts[i, 0] = q0
    pts[i, 1] = q1
    pts[i, 2] = q2
    grid[c] = i
    active[slot] = i


@njit(cache=True)
def bridson_region(grid, dims, lower, upper, h, c0, c1, mask, bshift, pts, off, cap, d, k, state, lin):
    """Seed slab range [c0, c1) of the (padded, dims incl. padding) grid; points are written to pts[off:off+cap].
    Returns the number of points written, or -1 if ``cap`` was too small."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    d2 = d * d
    active = np.empty(cap, np.int64)
    n = 0
    for sx in range(c0, c1):
        for sy in range(ny - 4):
            for sz in range(nz - 4):
                if mask[sx >> bshift, sy >> bshift, sz >> bshift] == 0:
                    continue
                if grid[((sx + 2) * ny + sy + 2) * nz + sz + 2] >= 0:
                    continue
                q0 = lower[0] + (sx + _next(state)) * h
                q1 = lower[1] + (sy + _next(state)) * h
                q2 = lower[2] + (sz + _next(state)) * h
                c = _valid(q0, q1, q2, lower, upper, h, dims, c0, c1, mask, bshift, grid, pts, lin, d2)
                if c < 0:
                    continue
                if n >= cap:
                    return -1
                _store(pts, grid, active, 0, c, off + n, q0, q1, q2)
                n += 1
                na = 1
                while na > 0:
                    a = int(_next(state) * na)
                    p = active[a]
                    p0 = pts[p, 0]
                    p1 = pts[p, 1]
                    p2 = pts[p, 2]
                    for _ in range(k):
                        # uniform in the shell d <= |q - p| <= 2d (rejection from the cube)
                        while True:
                            u0 = (4.0 * _next(state) - 2.0) * d
                            u1 = (4.0 * _next(state) - 2.0) * d
                            u2 = (4.0 * _next(state) - 2.0) * d
                            rr = u0 * u0 + u1 * u1 + u2 * u2
                            if rr >= d2 and rr <= 4.0 * d2:
                                break
                        q0 = p0 + u0
                        q1 = p1 + u1
                        q2 = p2 + u2
                        c = _valid(q0, q1, q2, lower, upper, h, dims, c0, c1, mask, bshift, grid, pts, lin, d2)
                        if c < 0:
                            continue
                        if n >= cap:
                            return -1
                        _store(pts, grid, active, na, c, off + n, q0, q1, q2)
                        na += 1
                        n += 1
                    na -= 1
                    active[a] = active[na]
    return n


@njit(cache=True, parallel=True)
def seed_slabs(dims, lower, upper, h, slab_c0, slab_c1, mask, bshift, caps, offsets, d, k, seed, offs):
    """Global seeding over slabs (see module docstring). Returns (pts buffer, counts per
    slab; -1 = capacity overflow)."""
    ns = slab_c0.shape[0]
    grid = np.full(dims[0] * dims[1] * dims[2], -1, np.int32)
    lin = _linear_offsets(offs, dims)
    pts = np.empty((offsets[ns], 3))
    counts = np.zeros(ns, np.int64)
    for phase in range(2):
        nphase = (ns - phase + 1) // 2
        for t in prange(nphase):
            s = 2 * t + phase
            state = _stream(seed, s)
            counts[s] = bridson_region(grid, dims, lower, upper, h, slab_c0[s], slab_c1[s], mask, bshift, pts,
                                       offsets[s], caps[s], d, k, state, lin)
    return pts, counts


@njit(cache=True, parallel=True)
def seed_boxes(lowers, uppers, d, k, seed, caps, offsets, offs):
    """Independent Poisson-disc sampling of every box (E,3)-(E,3), each with its own grid
    and random stream. Returns (pts buffer, counts per box; -1 = overflow)."""
    ne = lowers.shape[0]
    pts = np.empty((offsets[ne], 3))
    counts = np.zeros(ne, np.int64)
    h = d / math.sqrt(3.0)
    for e in prange(ne):
        dims = np.empty(3, np.int64)
        for a in range(3):
            dims[a] = max(1, int(math.ceil((uppers[e, a] - lowers[e, a]) / h))) + 4
        grid = np.full(dims[0] * dims[1] * dims[2], -1, np.int32)
        mask = np.ones((1, 1, 1), np.uint8)
        bshift = 62  # one mask block for the whole box (cell indices are < 2^62)
        lin = _linear_offsets(offs, dims)
        state = _stream(seed, e)
        lo = lowers[e].copy()
        up = uppers[e].copy()
        counts[e] = bridson_region(grid, dims, lo, up, h, 0, dims[0] - 4, mask, bshift, pts, offsets[e], caps[e],
                                   d, k, state, lin)
    return pts, counts
