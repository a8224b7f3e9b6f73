"""Cell-list builders: the tissue neighbour list (``tissue_neighbour_list``, wrapped by
``nlist.NeighbourList``), the bond CSR (``bond_csr``) and pair <-> CSR conversions.

Tissue list row i holds first the bonds of i (in the order of the bond CSR), then the
non-bonded neighbours within r_i + r_j + skin found by the cell list, in cell-scan order:
deterministic for any thread count.
"""
import math

import numba
import numpy as np
from numba import njit, prange


def pairs_to_csr(m, pairs, values):
    """CSR over both directions from undirected pairs (K,2): returns (ptr (m+1,), nbr (2K,),
    [v[order] for v in values]) with each value array (K,...) duplicated for both
    directions; rows sorted by neighbour index."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    src = np.concatenate([pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((dst, src))
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=m), out=ptr[1:])
    out = [np.concatenate([v, v])[order] for v in values]
    return ptr, dst[order], out


def csr_to_pairs(ptr, nbr):
    """Undirected pairs (K,2), i < j, from a CSR over both directions."""
    m = ptr.shape[0] - 1
    src = np.repeat(np.arange(m, dtype=np.int64), np.diff(ptr))
    keep = src < nbr
    return np.stack([src[keep], nbr[keep]], axis=1)


# ---------------------------------------------------------------------------------------
# Tissue neighbour list (wrapped by ab_models.nlist.NeighbourList): row i = the bonds of i in bond-CSR
# order (so bond k of row i has rest length bond_rest[bond_ptr[i] + k]), then the
# non-bonded agents within r_i + r_j + skin in cell-scan order. Neighbour indices int32
# (4 bytes per entry: the force kernel is bandwidth- and division-bound, not index-bound).

@njit(cache=True, parallel=True)
def _cell_coords(pos, lower, h, dims, cell):
    m = pos.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for i in prange(m):
        cx = min(max(int((pos[i, 0] - lower[0]) / h), 0), nx - 1)
        cy = min(max(int((pos[i, 1] - lower[1]) / h), 0), ny - 1)
        cz = min(max(int((pos[i, 2] - lower[2]) / h), 0), nz - 1)
        cell[i] = (cx * ny + cy) * nz + cz


@njit(cache=True)
def _cell_ids(cell, ncell):
    """(start (ncell+1,), agent ids sorted by cell (stable: agent order within a cell),
    the non-empty cells in order of their first agent) of a counting sort."""
    m = cell.shape[0]
    start = np.zeros(ncell + 1, np.int64)
    order = np.empty(min(m, ncell), np.int64)
    k = 0
    for i in range(m):
        c = cell[i]
        if start[c + 1] == 0:
            order[k] = c
            k += 1
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    ids = np.empty(m, np.int32)
    for i in range(m):
        c = cell[i]
        ids[fill[c]] = i
        fill[c] += 1
    return start, ids, order[:k]


@njit(cache=True, parallel=True)
def _sorted_copy(ids, pos, rad):
    """Positions (M,3) and radii (M,) in the cell-sorted order ``ids``."""
    m = ids.shape[0]
    cpos = np.empty((m, 3))
    crad = np.empty(m)
    for k in prange(m):
        i = ids[k]
        cpos[k, 0] = pos[i, 0]
        cpos[k, 1] = pos[i, 1]
        cpos[k, 2] = pos[i, 2]
        crad[k] = rad[i]
    return cpos, crad


def _counting_sort(cell, ncell, pos, rad):
    """start (ncell+1,), agent ids sorted by cell, their positions/radii copied in that
    order (contiguous reads in the scan), and the non-empty cells in order of their first
    agent (the scans visit cells in that order: with agents in Morton order, the rows
    they write are close together in memory)."""
    start, ids, order = _cell_ids(cell, ncell)
    cpos, crad = _sorted_copy(ids, pos, rad)
    return start, ids, cpos, crad, order


# ---------------------------------------------------------------------------------------
# Single-pass builders (used by the tissue): cells of size h/SUB with a (2 SUB + 1)^3
# stencil, z-runs of consecutive cells contiguous in the cell-sorted copy; a cell's stencil
# is gathered once for all its agents, cells visited in the order of their first agent. Each
# row is written into a capacity-bounded buffer in one pass; rows that overflow are
# rescanned into the final array (rare). Row contents are in cell-scan order: the result
# does not depend on the number of threads.

CAP = 16  # buffered non-bonded candidates per agent (overflowing rows are rescanned)
SUB = 1   # cells per interaction range along each axis (1: 3x3x3 stencil; 2 tests 42 % fewer candidates but
          # costs more in stencil bookkeeping: 1.40 vs 1.12 s CPU for the 1.77M-agent list, one thread, with
          # the per-agent scan this file had before the per-cell gather)


@njit(cache=True, parallel=True)
def _bounds(pos):
    """(lower (3,), upper (3,)) corners of the points pos (M,3), M >= 1: pos.min(axis=0) and
    pos.max(axis=0) (a NaN coordinate gives NaN on its axis), per chunk in parallel."""
    m = pos.shape[0]
    nch = 64
    size = (m + nch - 1) // nch
    part = np.empty((nch, 6))
    for c in prange(nch):
        first = min(c * size, m - 1)
        for k in range(3):
            part[c, k] = pos[first, k]
            part[c, 3 + k] = pos[first, k]
        for i in range(first, min(m, (c + 1) * size)):
            for k in range(3):
                part[c, k] = _nan_min(part[c, k], pos[i, k])
                part[c, 3 + k] = -_nan_min(-part[c, 3 + k], -pos[i, k])
    lo = part[0, :3].copy()
    hi = part[0, 3:].copy()
    for c in range(1, nch):
        for k in range(3):
            lo[k] = _nan_min(lo[k], part[c, k])
            hi[k] = -_nan_min(-hi[k], -part[c, 3 + k])
    return lo, hi


@njit(cache=True, inline="always")
def _nan_min(a, b):
    """min(a, b), NaN if either is NaN (as np.min)."""
    if math.isnan(a) or b < a:
        return a if math.isnan(a) else b
    return b if math.isnan(b) else a


def _grid(pos, reach):
    """Cell size (>= reach/SUB), dims and lower corner for a cell list whose +-SUB stencil
    covers every pair closer than ``reach``."""
    m = pos.shape[0]
    lo, hi = _bounds(np.ascontiguousarray(pos, dtype=np.float64))
    h = reach / SUB * (1.0 + 1e-12)
    ext = np.maximum(hi - lo, h)
    while np.prod(np.ceil(ext / h)) > 16 * m + 1000:
        h *= 1.26
    dims = np.maximum(np.ceil(ext / h).astype(np.int64), 1)
    return lo, h, dims


@njit(cache=True, inline="always")
def _stencil(c, dims, reach_sub):
    """Cell ranges [x0, x1) x [y0, y1) x [z0, z1) of the +-reach_sub stencil around cell c."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    cz = c % nz
    cy = (c // nz) % ny
    cx = c // (ny * nz)
    return (max(cx - reach_sub, 0), min(cx + reach_sub + 1, nx), max(cy - reach_sub, 0), min(cy + reach_sub + 1, ny),
            max(cz - reach_sub, 0), min(cz + reach_sub + 1, nz))


@njit(cache=True, inline="always")
def _z_run(start, ax, ay, z0, z1, dims):
    """Slots s0..s1-1 of the cell-sorted copy in cells (ax, ay, z0..z1-1): one contiguous run."""
    cc0 = (ax * dims[1] + ay) * dims[2]
    return start[cc0 + z0], start[cc0 + z1]


@njit(cache=True, inline="always")
def _excluded(i, j, mark, bptr, bnbr):
    """True if j is i or bonded to i: mark[j] == i if a stamp array is given (mark.size > 0),
    else a search of i's bond row."""
    if mark.shape[0] > 0:
        return mark[j] == i
    if j == i:
        return True
    for e in range(bptr[i], bptr[i + 1]):
        if bnbr[e] == j:
            return True
    return False


@njit(cache=True, inline="always")
def _scan_row(i, xi, yi, zi, ri, c, start, ids, cpos, crad, dims, reach_sub, mark, bptr, bnbr, out, o, cap):
    """Non-bonded j != i with |x_j - x_i| < ri + crad_j (ri includes the skin), in cell-scan
    order; writes the first ``cap`` into out[o:], returns the count."""
    k = 0
    x0, x1, y0, y1, z0, z1 = _stencil(c, dims, reach_sub)
    for ax in range(x0, x1):
        for ay in range(y0, y1):
            s0, s1 = _z_run(start, ax, ay, z0, z1, dims)
            for s in range(s0, s1):
                dx = cpos[s, 0] - xi
                dy = cpos[s, 1] - yi
                dz = cpos[s, 2] - zi
                lim = ri + crad[s]
                if dx * dx + dy * dy + dz * dz < lim * lim:
                    j = ids[s]
                    if _excluded(i, j, mark, bptr, bnbr):
                        continue
                    if k < cap:
                        out[o + k] = j
                    k += 1
    return k


MARK_BLOCKS_PER_THREAD = 2  # cell blocks of the buffered scan per Numba thread (each block fills an (M,) stamp
                            # array: 16 blocks cost 10 % more CPU than 4 on the 1.77M-agent list)
NO_MARK = np.zeros(0, np.int32)


@njit(cache=True, inline="always")
def _row_in_gathered(i, xi, yi, zi, ri, gx, gy, gz, gr, gi, n, hit, mark, out, o, cap):
    """_scan_row on the n candidates of i's stencil gathered by _gather (same candidates,
    same order, same arithmetic): first the branch-free distance test of all of them
    (indices of the hits into ``hit``), then the stamp test (mark[j] == i: j is i or bonded
    to i) on the hits only; writes the first ``cap`` into out[o:], returns the count."""
    nh = 0
    for q in range(n):
        dx = gx[q] - xi
        dy = gy[q] - yi
        dz = gz[q] - zi
        lim = ri + gr[q]
        hit[nh] = q
        nh += dx * dx + dy * dy + dz * dz < lim * lim
    k = 0
    for p in range(nh):
        j = gi[hit[p]]
        if mark[j] == i:
            continue
        if k < cap:
            out[o + k] = j
        k += 1
    return k


@njit(cache=True, parallel=True)
def _scan_buffered(order, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, cap, counts, gcap, nblocks):
    """Non-bonded neighbours of every agent into buf[i*cap:] (first cap) and counts, cell by
    cell: a cell's stencil is gathered once into contiguous scratch buffers for all its
    agents (``_gather``, cell-scan order), the non-empty cells visited in the given
    ``order``, in ``nblocks`` blocks. The bonded test is a stamp array per block
    (mark[j] == i iff j is bonded to i or j == i) instead of a search of i's bond row. Rows
    are independent, so the result does not depend on the blocks or threads."""
    m = ids.shape[0]
    nc = order.shape[0]
    per = (nc + nblocks - 1) // nblocks
    for blk in prange(nblocks):
        mark = np.full(m, -1, np.int32)
        gx, gy, gz, gr, gi = _scratch(gcap)
        hit = np.empty(gcap, np.int64)
        for oc in range(blk * per, min(nc, (blk + 1) * per)):
            c = order[oc]
            n = _gather(c, start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi)
            for s in range(start[c], start[c + 1]):
                i = ids[s]
                for e in range(bptr[i], bptr[i + 1]):
                    j = bnbr[e]
                    if 0 <= j < m:
                        mark[j] = i
                mark[i] = i
                counts[i] = _row_in_gathered(i, cpos[s, 0], cpos[s, 1], cpos[s, 2], crad[s] + skin, gx, gy, gz, gr,
                                             gi, n, hit, mark, buf, i * cap, cap)


@njit(cache=True, parallel=True)
def _assemble(pos, rad, cell, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, cap, counts, ptr,
              nbr, no_mark):
    m = pos.shape[0]
    for i in prange(m):
        o = ptr[i]
        for e in range(bptr[i], bptr[i + 1]):
            nbr[o] = bnbr[e]
            o += 1
        n = counts[i]
        if n <= cap:
            for k in range(n):
                nbr[o + k] = buf[i * cap + k]
        else:  # overflow: rescan straight into the final row (same order; bonds searched, no stamp array)
            _scan_row(i, pos[i, 0], pos[i, 1], pos[i, 2], rad[i] + skin, cell[i], start, ids, cpos, crad, dims,
                      reach_sub, no_mark, bptr, bnbr, nbr, o, n)


def tissue_neighbour_list(pos, rad, skin, bptr, bnbr):
    """(ptr (M+1,) int64, nbr (E,) int32, n_contact (M,) int64): row i = bonds of i, then
    all non-bonded j with d_ij < r_i + r_j + skin (mm) in cell-scan order, in one buffered
    scan. pos (M,3) mm, rad (M,) mm, bptr (M+1,) / bnbr (2K,) the bond CSR."""
    m = pos.shape[0]
    lo, h, dims = _grid(pos, 2.0 * float(rad.max()) + skin)
    reach_sub = int(np.ceil((2.0 * float(rad.max()) + skin) / h))
    cell = np.empty(m, np.int64)
    _cell_coords(pos, lo, h, dims, cell)
    start, ids, cpos, crad, order = _counting_sort(cell, int(np.prod(dims)), pos, rad)
    counts = np.empty(m, np.int64)
    buf = np.empty(m * CAP, np.int32)
    _scan_buffered(order, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, CAP, counts,
                   _stencil_cap(start, reach_sub), MARK_BLOCKS_PER_THREAD * numba.get_num_threads())
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(counts + np.diff(bptr), out=ptr[1:])
    nbr = np.empty(int(ptr[-1]), np.int32)
    _assemble(pos, rad, cell, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, CAP, counts, ptr, nbr,
              NO_MARK)
    return ptr, nbr, counts


# ---------------------------------------------------------------------------------------
# Bond CSR straight from a cell list (make_tissue, build_bonds): row i = all j != i with
# d_ij < cutoff (r_i + r_j), sorted by j; one buffered scan as above.

BOND_CAP = 24


@njit(cache=True, parallel=True)
def _bond_assemble(pos, rad, cutoff, cell, start, ids, cpos, crad, dims, reach_sub, buf, cap, counts, ptr, nbr,
                   length, contact, gcap):
    m = pos.shape[0]
    for i in prange(m):
        o = ptr[i]
        n = counts[i]
        if n <= cap:
            for k in range(n):
                nbr[o + k] = buf[i * cap + k]
        else:  # overflow: rescan straight into the final row (rare: a scratch gather of its own)
            gx, gy, gz, gr, gi = _scratch(gcap)
            ng = _gather(cell[i], start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi)
            _bond_candidates(i, pos[i, 0], pos[i, 1], pos[i, 2], rad[i], cutoff, gx, gy, gz, gr, gi, ng, nbr, o, n)
        for e in range(o, o + n):
            j = nbr[e]
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            length[e] = math.sqrt(dx * dx + dy * dy + dz * dz)
            contact[e] = rad[i] + rad[j]


def bond_csr(pos, rad, cutoff):
    """Bonds d_ij < cutoff (r_i + r_j) as a CSR over both directions, rows sorted by
    neighbour: (ptr (M+1,) int64, nbr (2K,) int64, length (2K,) mm, contact r_i + r_j (2K,) mm)."""
    m = pos.shape[0]
    if m < 2:
        return np.zeros(m + 1, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    reach = float(cutoff) * 2.0 * float(rad.max())
    lo, h, dims = _grid(pos, reach)
    reach_sub = int(np.ceil(reach / h))
    cell = np.empty(m, np.int64)
    _cell_coords(pos, lo, h, dims, cell)
    start, ids, cpos, crad, order = _counting_sort(cell, int(np.prod(dims)), pos, rad)
    counts = np.empty(m, np.int64)
    buf = np.empty(m * BOND_CAP, np.int32)
    gcap = _stencil_cap(start, reach_sub)
    _bond_cells(start, ids, cpos, crad, float(cutoff), dims, reach_sub, buf, BOND_CAP, counts, gcap)
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(counts, out=ptr[1:])
    nbr = np.empty(int(ptr[-1]), np.int64)
    length = np.empty(int(ptr[-1]))
    contact = np.empty(int(ptr[-1]))
    _bond_assemble(pos, rad, float(cutoff), cell, start, ids, cpos, crad, dims, reach_sub, buf, BOND_CAP, counts,
                   ptr, nbr, length, contact, gcap)
    return ptr, nbr, length, contact


# ---------------------------------------------------------------------------------------
# Cell-blocked bond scan (bond_csr's first pass): the candidates of a cell's stencil are
# gathered once into a contiguous scratch buffer and every agent of that cell tests them in
# one flat loop (no per-agent stencil bookkeeping). Same rows, same order as _bond_row.

NBLOCK = 512


@njit(cache=True, inline="always")
def _scratch(gcap):
    """Empty (gcap,) buffers for _gather: x, y, z (mm), radius (mm), agent id."""
    return np.empty(gcap), np.empty(gcap), np.empty(gcap), np.empty(gcap), np.empty(gcap, np.int32)


@njit(cache=True, inline="always")
def _gather(c, start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi):
    """The agents of cell c's stencil, in cell-scan order, into the scratch buffers; returns their count."""
    x0, x1, y0, y1, z0, z1 = _stencil(c, dims, reach_sub)
    n = 0
    for ax in range(x0, x1):
        for ay in range(y0, y1):
            s0, s1 = _z_run(start, ax, ay, z0, z1, dims)
            for s in range(s0, s1):
                gx[n] = cpos[s, 0]
                gy[n] = cpos[s, 1]
                gz[n] = cpos[s, 2]
                gr[n] = crad[s]
                gi[n] = ids[s]
                n += 1
    return n


@njit(cache=True, inline="always")
def _bond_candidates(i, xi, yi, zi, ri, cutoff, gx, gy, gz, gr, gi, n, out, o, cap):
    """The bonds of agent i (at xi, yi, zi, radius ri mm) among the n gathered candidates:
    every j != i with d < cutoff (r_i + r_j), the first ``cap`` written sorted by j into
    out[o:]; returns the count."""
    k = 0
    for q in range(n):
        dx = gx[q] - xi
        dy = gy[q] - yi
        dz = gz[q] - zi
        if math.sqrt(dx * dx + dy * dy + dz * dz) < cutoff * (ri + gr[q]):
            j = gi[q]
            if j == i:
                continue
            if k < cap:  # insertion into the sorted row
                p = k
                while p > 0 and out[o + p - 1] > j:
                    out[o + p] = out[o + p - 1]
                    p -= 1
                out[o + p] = j
            k += 1
    return k


@njit(cache=True, parallel=True)
def _bond_cells(start, ids, cpos, crad, cutoff, dims, reach_sub, buf, cap, counts, gcap):
    """Bond counts of every agent into counts and the first ``cap`` bonds into buf[i*cap:],
    cell by cell (a cell's stencil gathered once for all its agents)."""
    ncell = start.shape[0] - 1
    per = (ncell + NBLOCK - 1) // NBLOCK
    for blk in prange(NBLOCK):
        gx, gy, gz, gr, gi = _scratch(gcap)
        for c in range(blk * per, min(ncell, (blk + 1) * per)):
            if start[c + 1] == start[c]:
                continue
            n = _gather(c, start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi)
            for s in range(start[c], start[c + 1]):
                i = ids[s]
                counts[i] = _bond_candidates(i, cpos[s, 0], cpos[s, 1], cpos[s, 2], crad[s], cutoff, gx, gy, gz, gr,
                                             gi, n, buf, i * cap, cap)


def _stencil_cap(start, reach_sub):
    occ = int(np.diff(start).max()) if start.shape[0] > 1 else 0
    return max(1, occ * (2 * reach_sub + 1) ** 3)
