"""Neighbour lists: a Numba cell list that finds all pairs closer than r_i + r_j + skin,
merged with the bonds into one CSR list over both directions (see ``kernels``).

Row i holds first the bonds of i (in the order of the bond CSR), then the non-bonded
neighbours found by the cell list, in cell-scan order: deterministic for any thread count.
"""
import math

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _bin_agents(pos, lower, h, dims):
    """Counting sort of agents into cubic cells of size h: returns (cell of each agent,
    cell start offsets (ncells+1,), agents sorted by cell)."""
    m = pos.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    cell = np.empty(m, np.int64)
    for i in range(m):
        cx = min(max(int((pos[i, 0] - lower[0]) / h), 0), nx - 1)
        cy = min(max(int((pos[i, 1] - lower[1]) / h), 0), ny - 1)
        cz = min(max(int((pos[i, 2] - lower[2]) / h), 0), nz - 1)
        cell[i] = (cx * ny + cy) * nz + cz
    ncell = nx * ny * nz
    start = np.zeros(ncell + 1, np.int64)
    for i in range(m):
        start[cell[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    sorted_ = np.empty(m, np.int64)
    for i in range(m):
        c = cell[i]
        sorted_[fill[c]] = i
        fill[c] += 1
    return cell, start, sorted_


@njit(cache=True)
def _is_bonded(i, j, bptr, bnbr):
    for e in range(bptr[i], bptr[i + 1]):
        if bnbr[e] == j:
            return True
    return False


@njit(cache=True, parallel=True)
def _scan(pos, rad, skin, cell, start, sorted_, dims, bptr, bnbr, counts, ptr, nbr, fill):
    """Pass 1 (fill=False): count non-bonded neighbours of each agent into counts.
    Pass 2 (fill=True): write them into nbr at ptr[i] + (bond count of i) + k."""
    m = pos.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for i in prange(m):
        c = cell[i]
        cz = c % nz
        cy = (c // nz) % ny
        cx = c // (ny * nz)
        k = 0
        base = 0
        if fill:
            base = ptr[i] + bptr[i + 1] - bptr[i]
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = rad[i]
        for ax in range(max(cx - 1, 0), min(cx + 2, nx)):
            for ay in range(max(cy - 1, 0), min(cy + 2, ny)):
                for az in range(max(cz - 1, 0), min(cz + 2, nz)):
                    cc = (ax * ny + ay) * nz + az
                    for s in range(start[cc], start[cc + 1]):
                        j = sorted_[s]
                        if j == i:
                            continue
                        dx = pos[j, 0] - xi
                        dy = pos[j, 1] - yi
                        dz = pos[j, 2] - zi
                        lim = ri + rad[j] + skin
                        if dx * dx + dy * dy + dz * dz < lim * lim:
                            if _is_bonded(i, j, bptr, bnbr):
                                continue
                            if fill:
                                nbr[base + k] = j
                            k += 1
        if not fill:
            counts[i] = k


@njit(cache=True, parallel=True)
def _copy_bonds(bptr, bnbr, brest, bcoef, ptr, nbr, rest, coef_row):
    m = bptr.shape[0] - 1
    for i in prange(m):
        o = ptr[i]
        for e in range(bptr[i], bptr[i + 1]):
            nbr[o] = bnbr[e]
            rest[o] = brest[e]
            coef_row[o] = bcoef[e]
            o += 1
        for e in range(o, ptr[i + 1]):
            rest[e] = 0.0
            coef_row[e] = 0


def merged_neighbour_list(pos, rad, skin, bptr, bnbr, brest, bcoef):
    """Merge the bond CSR (bptr (M+1,), bnbr, brest mm, bcoef rows) with all non-bonded
    pairs at d < r_i + r_j + skin. Returns (ptr, nbr, rest, coef_row); rest = 0 marks a
    repulsion-only entry."""
    m = pos.shape[0]
    if m == 0:
        return (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64))
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    h = 2.0 * float(rad.max()) + skin
    ext = np.maximum(hi - lo, h)
    # keep the cell count bounded (a few per agent) for sparse or very elongated clouds
    while np.prod(np.ceil(ext / h)) > 4 * m + 1000:
        h *= 1.26
    dims = np.maximum(np.ceil(ext / h).astype(np.int64), 1)
    cell, start, sorted_ = _bin_agents(pos, lo, h, dims)
    counts = np.zeros(m, np.int64)
    dummy = np.zeros(1, np.int64)
    _scan(pos, rad, skin, cell, start, sorted_, dims, bptr, bnbr, counts, dummy, dummy, False)
    per_row = counts + np.diff(bptr)
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(per_row, out=ptr[1:])
    nbr = np.empty(ptr[-1], np.int64)
    rest = np.empty(ptr[-1], np.float64)
    coef_row = np.empty(ptr[-1], np.int64)
    _copy_bonds(bptr, bnbr, brest, bcoef, ptr, nbr, rest, coef_row)
    _scan(pos, rad, skin, cell, start, sorted_, dims, bptr, bnbr, counts, ptr, nbr, True)
    return ptr, nbr, rest, coef_row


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
# Tissue neighbour list (used by ab_models.dynamics): row i = the bonds of i in bond-CSR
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
def _counting_sort(cell, ncell, pos, rad):
    """start (ncell+1,), agent ids sorted by cell, and their positions/radii copied in
    that order (contiguous reads in the scan)."""
    m = cell.shape[0]
    start = np.zeros(ncell + 1, np.int64)
    for i in range(m):
        start[cell[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    ids = np.empty(m, np.int32)
    cpos = np.empty((m, 3))
    crad = np.empty(m)
    for i in range(m):
        c = cell[i]
        k = fill[c]
        ids[k] = i
        cpos[k, 0] = pos[i, 0]
        cpos[k, 1] = pos[i, 1]
        cpos[k, 2] = pos[i, 2]
        crad[k] = rad[i]
        fill[c] = k + 1
    return start, ids, cpos, crad


@njit(cache=True, parallel=True)
def _scan32(pos, rad, skin, cell, start, ids, cpos, crad, dims, bptr, bnbr, ptr, nbr, counts, fill):
    """fill=False: counts[i] = number of non-bonded neighbours of i. fill=True: write the
    bonds of i and then those neighbours into nbr[ptr[i]:ptr[i+1]]."""
    m = pos.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for i in prange(m):
        c = cell[i]
        cz = c % nz
        cy = (c // nz) % ny
        cx = c // (ny * nz)
        b0 = bptr[i]
        b1 = bptr[i + 1]
        o = 0
        if fill:
            o = ptr[i]
            for e in range(b0, b1):
                nbr[o] = bnbr[e]
                o += 1
        k = 0
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = rad[i] + skin
        for ax in range(max(cx - 1, 0), min(cx + 2, nx)):
            for ay in range(max(cy - 1, 0), min(cy + 2, ny)):
                cc0 = (ax * ny + ay) * nz
                s0 = start[cc0 + max(cz - 1, 0)]
                s1 = start[cc0 + min(cz + 2, nz)]
                for s in range(s0, s1):  # three consecutive z cells are contiguous
                    dx = cpos[s, 0] - xi
                    dy = cpos[s, 1] - yi
                    dz = cpos[s, 2] - zi
                    lim = ri + crad[s]
                    if dx * dx + dy * dy + dz * dz < lim * lim:
                        j = ids[s]
                        if j == i:
                            continue
                        bonded = False
                        for e in range(b0, b1):
                            if bnbr[e] == j:
                                bonded = True
                                break
                        if bonded:
                            continue
                        if fill:
                            nbr[o + k] = j
                        k += 1
        if not fill:
            counts[i] = k


def tissue_neighbour_list_2p(pos, rad, skin, bptr, bnbr):
    """(ptr (M+1,) int64, nbr (E,) int32, n_contact (M,) int64): row i = bonds of i, then
    all non-bonded j with d_ij < r_i + r_j + skin (see above)."""
    m = pos.shape[0]
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    h = 2.0 * float(rad.max()) + skin
    ext = np.maximum(hi - lo, h)
    while np.prod(np.ceil(ext / h)) > 4 * m + 1000:
        h *= 1.26
    dims = np.maximum(np.ceil(ext / h).astype(np.int64), 1)
    cell = np.empty(m, np.int64)
    _cell_coords(pos, lo, h, dims, cell)
    start, ids, cpos, crad = _counting_sort(cell, int(np.prod(dims)), pos, rad)
    counts = np.zeros(m, np.int64)
    d32 = np.zeros(1, np.int32)
    d64 = np.zeros(1, np.int64)
    _scan32(pos, rad, skin, cell, start, ids, cpos, crad, dims, bptr, bnbr, d64, d32, counts, False)
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(counts + np.diff(bptr), out=ptr[1:])
    nbr = np.empty(int(ptr[-1]), np.int32)
    _scan32(pos, rad, skin, cell, start, ids, cpos, crad, dims, bptr, bnbr, ptr, nbr, counts, True)
    return ptr, nbr, counts


# ---------------------------------------------------------------------------------------
# Single-pass builders (used by the tissue): cells of size h/SUB with a (2 SUB + 1)^3
# stencil, z-runs of consecutive cells contiguous in the cell-sorted copy, agents visited
# in agent (Morton) order. Each
# row is written into a capacity-bounded buffer in one pass; rows that overflow are
# rescanned into the final array (rare). Row contents are in cell-scan order: the result
# does not depend on the number of threads.

CAP = 16  # buffered non-bonded candidates per agent (overflowing rows are rescanned)
SUB = 1   # cells per interaction range along each axis (1: 3x3x3 stencil; 2 tests 42 % fewer candidates but
          # costs more in stencil bookkeeping: 1.40 vs 1.12 s CPU for the 1.77M-agent list, one thread)


def _grid(pos, reach):
    """Cell size (>= reach/SUB), dims and lower corner for a cell list whose +-SUB stencil
    covers every pair closer than ``reach``."""
    m = pos.shape[0]
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    h = reach / SUB * (1.0 + 1e-12)
    ext = np.maximum(hi - lo, h)
    while np.prod(np.ceil(ext / h)) > 16 * m + 1000:
        h *= 1.26
    dims = np.maximum(np.ceil(ext / h).astype(np.int64), 1)
    return lo, h, dims


@njit(cache=True, inline="always")
def _scan_row(i, xi, yi, zi, ri, c, start, ids, cpos, crad, dims, reach_sub, bptr, bnbr, out, o, cap):
    """Non-bonded j != i with |x_j - x_i| < ri + crad_j (ri includes the skin); writes the
    first ``cap`` into out[o:], returns the count."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    cz = c % nz
    cy = (c // nz) % ny
    cx = c // (ny * nz)
    b0 = bptr[i]
    b1 = bptr[i + 1]
    k = 0
    for ax in range(max(cx - reach_sub, 0), min(cx + reach_sub + 1, nx)):
        for ay in range(max(cy - reach_sub, 0), min(cy + reach_sub + 1, ny)):
            cc0 = (ax * ny + ay) * nz
            s0 = start[cc0 + max(cz - reach_sub, 0)]
            s1 = start[cc0 + min(cz + reach_sub + 1, nz)]
            for s in range(s0, s1):
                dx = cpos[s, 0] - xi
                dy = cpos[s, 1] - yi
                dz = cpos[s, 2] - zi
                lim = ri + crad[s]
                if dx * dx + dy * dy + dz * dz < lim * lim:
                    j = ids[s]
                    if j == i:
                        continue
                    bonded = False
                    for e in range(b0, b1):
                        if bnbr[e] == j:
                            bonded = True
                            break
                    if bonded:
                        continue
                    if k < cap:
                        out[o + k] = j
                    k += 1
    return k


MARK_BLOCKS = 16  # agent blocks of the buffered scan (each marks the bonds of its agent in an (M,) stamp array)


@njit(cache=True, parallel=True)
def _scan_buffered(pos, rad, cell, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, cap, counts):
    """Non-bonded neighbours of every agent into buf[i*cap:] (first cap) and counts. The
    bonded test is a stamp array per block (mark[j] == i iff j is bonded to i or j == i)
    instead of a search of i's bond row: half the cost of the scan. Rows are independent,
    so the result does not depend on the blocks or threads."""
    m = pos.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    per = (m + MARK_BLOCKS - 1) // MARK_BLOCKS
    for blk in prange(MARK_BLOCKS):
        mark = np.full(m, -1, np.int32)
        for i in range(blk * per, min(m, (blk + 1) * per)):
            for e in range(bptr[i], bptr[i + 1]):
                j = bnbr[e]
                if 0 <= j < m:
                    mark[j] = i
            mark[i] = i
            c = cell[i]
            cz = c % nz
            cy = (c // nz) % ny
            cx = c // (ny * nz)
            xi = pos[i, 0]
            yi = pos[i, 1]
            zi = pos[i, 2]
            ri = rad[i] + skin
            k = 0
            o = i * cap
            for ax in range(max(cx - reach_sub, 0), min(cx + reach_sub + 1, nx)):
                for ay in range(max(cy - reach_sub, 0), min(cy + reach_sub + 1, ny)):
                    cc0 = (ax * ny + ay) * nz
                    for s in range(start[cc0 + max(cz - reach_sub, 0)], start[cc0 + min(cz + reach_sub + 1, nz)]):
                        dx = cpos[s, 0] - xi
                        dy = cpos[s, 1] - yi
                        dz = cpos[s, 2] - zi
                        lim = ri + crad[s]
                        if dx * dx + dy * dy + dz * dz < lim * lim:
                            j = ids[s]
                            if mark[j] == i:
                                continue
                            if k < cap:
                                buf[o + k] = j
                            k += 1
            counts[i] = k


@njit(cache=True, parallel=True)
def _assemble(pos, rad, cell, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, cap, counts, ptr,
              nbr):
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
        else:  # overflow: rescan straight into the final row (same order)
            _scan_row(i, pos[i, 0], pos[i, 1], pos[i, 2], rad[i] + skin, cell[i], start, ids, cpos, crad, dims,
                      reach_sub, bptr, bnbr, nbr, o, n)


def tissue_neighbour_list(pos, rad, skin, bptr, bnbr):
    """(ptr (M+1,) int64, nbr (E,) int32, n_contact (M,) int64): row i = bonds of i, then
    all non-bonded j with d_ij < r_i + r_j + skin in cell-scan order; one scan (the
    previous two-pass builder is kept as :func:`tissue_neighbour_list_2p`, same sets)."""
    m = pos.shape[0]
    lo, h, dims = _grid(pos, 2.0 * float(rad.max()) + skin)
    reach_sub = int(np.ceil((2.0 * float(rad.max()) + skin) / h))
    cell = np.empty(m, np.int64)
    _cell_coords(pos, lo, h, dims, cell)
    start, ids, cpos, crad = _counting_sort(cell, int(np.prod(dims)), pos, rad)
    counts = np.empty(m, np.int64)
    buf = np.empty(m * CAP, np.int32)
    _scan_buffered(pos, rad, cell, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, CAP, counts)
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(counts + np.diff(bptr), out=ptr[1:])
    nbr = np.empty(int(ptr[-1]), np.int32)
    _assemble(pos, rad, cell, start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, CAP, counts, ptr, nbr)
    return ptr, nbr, counts


# ---------------------------------------------------------------------------------------
# Bond CSR straight from a cell list (make_tissue, build_bonds): row i = all j != i with
# d_ij < cutoff (r_i + r_j), sorted by j; one buffered scan as above.

BOND_CAP = 24


@njit(cache=True, inline="always")
def _bond_row(i, xi, yi, zi, ri, cutoff, c, start, ids, cpos, crad, dims, reach_sub, out, o, cap):
    nx, ny, nz = dims[0], dims[1], dims[2]
    cz = c % nz
    cy = (c // nz) % ny
    cx = c // (ny * nz)
    k = 0
    for ax in range(max(cx - reach_sub, 0), min(cx + reach_sub + 1, nx)):
        for ay in range(max(cy - reach_sub, 0), min(cy + reach_sub + 1, ny)):
            cc0 = (ax * ny + ay) * nz
            s0 = start[cc0 + max(cz - reach_sub, 0)]
            s1 = start[cc0 + min(cz + reach_sub + 1, nz)]
            for s in range(s0, s1):
                dx = cpos[s, 0] - xi
                dy = cpos[s, 1] - yi
                dz = cpos[s, 2] - zi
                lim = cutoff * (ri + crad[s])
                if math.sqrt(dx * dx + dy * dy + dz * dz) < lim:
                    j = ids[s]
                    if j == i:
                        continue
                    if k < cap:  # insertion into the sorted row
                        q = k
                        while q > 0 and out[o + q - 1] > j:
                            out[o + q] = out[o + q - 1]
                            q -= 1
                        out[o + q] = j
                    k += 1
    return k


@njit(cache=True, parallel=True)
def _bond_scan(pos, rad, cutoff, cell, start, ids, cpos, crad, dims, reach_sub, buf, cap, counts):
    m = pos.shape[0]
    for i in prange(m):
        counts[i] = _bond_row(i, pos[i, 0], pos[i, 1], pos[i, 2], rad[i], cutoff, cell[i], start, ids, cpos, crad,
                              dims, reach_sub, buf, i * cap, cap)


@njit(cache=True, parallel=True)
def _bond_assemble(pos, rad, cutoff, cell, start, ids, cpos, crad, dims, reach_sub, buf, cap, counts, ptr, nbr,
                   length, contact):
    m = pos.shape[0]
    for i in prange(m):
        o = ptr[i]
        n = counts[i]
        if n <= cap:
            for k in range(n):
                nbr[o + k] = buf[i * cap + k]
        else:
            _bond_row(i, pos[i, 0], pos[i, 1], pos[i, 2], rad[i], cutoff, cell[i], start, ids, cpos, crad, dims,
                      reach_sub, nbr, o, n)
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
    start, ids, cpos, crad = _counting_sort(cell, int(np.prod(dims)), pos, rad)
    counts = np.empty(m, np.int64)
    buf = np.empty(m * BOND_CAP, np.int32)
    _bond_cells(start, ids, cpos, crad, float(cutoff), dims, reach_sub, buf, BOND_CAP, counts,
                _stencil_cap(start, reach_sub))
    ptr = np.zeros(m + 1, np.int64)
    np.cumsum(counts, out=ptr[1:])
    nbr = np.empty(int(ptr[-1]), np.int64)
    length = np.empty(int(ptr[-1]))
    contact = np.empty(int(ptr[-1]))
    _bond_assemble(pos, rad, float(cutoff), cell, start, ids, cpos, crad, dims, reach_sub, buf, BOND_CAP, counts,
                   ptr, nbr, length, contact)
    return ptr, nbr, length, contact


# ---------------------------------------------------------------------------------------
# Cell-blocked scans: the candidates of a cell's stencil are gathered once into a
# contiguous scratch buffer and every agent of that cell tests them in one flat loop
# (no per-agent stencil bookkeeping). Same rows, same order as the per-agent scans.

NBLOCK = 512


@njit(cache=True, inline="always")
def _gather(c, start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi):
    nx, ny, nz = dims[0], dims[1], dims[2]
    cz = c % nz
    cy = (c // nz) % ny
    cx = c // (ny * nz)
    n = 0
    for ax in range(max(cx - reach_sub, 0), min(cx + reach_sub + 1, nx)):
        for ay in range(max(cy - reach_sub, 0), min(cy + reach_sub + 1, ny)):
            cc0 = (ax * ny + ay) * nz
            for s in range(start[cc0 + max(cz - reach_sub, 0)], start[cc0 + min(cz + reach_sub + 1, nz)]):
                gx[n] = cpos[s, 0]
                gy[n] = cpos[s, 1]
                gz[n] = cpos[s, 2]
                gr[n] = crad[s]
                gi[n] = ids[s]
                n += 1
    return n


@njit(cache=True, parallel=True)
def _scan_cells(start, ids, cpos, crad, skin, dims, reach_sub, bptr, bnbr, buf, cap, counts, gcap):
    ncell = start.shape[0] - 1
    per = (ncell + NBLOCK - 1) // NBLOCK
    for blk in prange(NBLOCK):
        gx = np.empty(gcap)
        gy = np.empty(gcap)
        gz = np.empty(gcap)
        gr = np.empty(gcap)
        gi = np.empty(gcap, np.int32)
        for c in range(blk * per, min(ncell, (blk + 1) * per)):
            if start[c + 1] == start[c]:
                continue
            n = _gather(c, start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi)
            for s in range(start[c], start[c + 1]):
                i = ids[s]
                xi = cpos[s, 0]
                yi = cpos[s, 1]
                zi = cpos[s, 2]
                ri = crad[s] + skin
                b0 = bptr[i]
                b1 = bptr[i + 1]
                o = i * cap
                k = 0
                for q in range(n):
                    dx = gx[q] - xi
                    dy = gy[q] - yi
                    dz = gz[q] - zi
                    lim = ri + gr[q]
                    if dx * dx + dy * dy + dz * dz < lim * lim:
                        j = gi[q]
                        if j == i:
                            continue
                        bonded = False
                        for e in range(b0, b1):
                            if bnbr[e] == j:
                                bonded = True
                                break
                        if bonded:
                            continue
                        if k < cap:
                            buf[o + k] = j
                        k += 1
                counts[i] = k


@njit(cache=True, parallel=True)
def _bond_cells(start, ids, cpos, crad, cutoff, dims, reach_sub, buf, cap, counts, gcap):
    ncell = start.shape[0] - 1
    per = (ncell + NBLOCK - 1) // NBLOCK
    for blk in prange(NBLOCK):
        gx = np.empty(gcap)
        gy = np.empty(gcap)
        gz = np.empty(gcap)
        gr = np.empty(gcap)
        gi = np.empty(gcap, np.int32)
        for c in range(blk * per, min(ncell, (blk + 1) * per)):
            if start[c + 1] == start[c]:
                continue
            n = _gather(c, start, cpos, crad, ids, dims, reach_sub, gx, gy, gz, gr, gi)
            for s in range(start[c], start[c + 1]):
                i = ids[s]
                xi = cpos[s, 0]
                yi = cpos[s, 1]
                zi = cpos[s, 2]
                ri = crad[s]
                o = i * cap
                k = 0
                for q in range(n):
                    dx = gx[q] - xi
                    dy = gy[q] - yi
                    dz = gz[q] - zi
                    lim = cutoff * (ri + gr[q])
                    if math.sqrt(dx * dx + dy * dy + dz * dz) < lim:
                        j = gi[q]
                        if j == i:
                            continue
                        if k < cap:
                            p = k
                            while p > 0 and buf[o + p - 1] > j:
                                buf[o + p] = buf[o + p - 1]
                                p -= 1
                            buf[o + p] = j
                        k += 1
                counts[i] = k


def _stencil_cap(start, reach_sub):
    occ = int(np.diff(start).max()) if start.shape[0] > 1 else 0
    return max(1, occ * (2 * reach_sub + 1) ** 3)


# ---------------------------------------------------------------------------------------
# Chunk-split ("half") list for the force kernel kernels.forces_half_fast: agents are cut
# into NCHUNK fixed blocks of consecutive (Morton-ordered) agents, block c = agents
# [c size, (c+1) size), size = ceil(M / NCHUNK) (the same blocks as the kernels' reduction
# chunks). Row i = hptr[i]:hptr[i+1] of hnbr (int32), in the order of the full list:
#   * hptr[i]:hmid[i]    the neighbours j > i in the SAME block (each such pair stored once,
#                        evaluated once; the owning thread adds +F to i and -F to j),
#   * hmid[i]:hptr[i+1]  the neighbours in OTHER blocks (stored from both sides, each side
#                        adds its own force only: no thread writes another block's agents).
# A non-bonded (repulsion-only) entry is stored as ~j (< 0). The blocks do not depend on
# the number of threads, so neither does the result. With Morton order about 6 % of the
# entries cross blocks (paper vessel, 64 blocks): 0.53 evaluations per directed entry.

@njit(cache=True, parallel=True)
def _split_counts(ptr, nbr, size, cnt_a, cnt_b):
    m = ptr.shape[0] - 1
    for i in prange(m):
        lo = (i // size) * size
        hi = lo + size
        a = 0
        b = 0
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            if lo <= j < hi:
                if j > i:
                    a += 1
            else:
                b += 1
        cnt_a[i] = a
        cnt_b[i] = b


@njit(cache=True, parallel=True)
def _split_fill(ptr, nbr, bptr, size, hptr, hmid, hnbr):
    m = ptr.shape[0] - 1
    for i in prange(m):
        lo = (i // size) * size
        hi = lo + size
        nb = bptr[i + 1] - bptr[i]
        oa = hptr[i]
        ob = hmid[i]
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            code = j if e - ptr[i] < nb else ~j
            if lo <= j < hi:
                if j > i:
                    hnbr[oa] = code
                    oa += 1
            else:
                hnbr[ob] = code
                ob += 1


def split_neighbour_list(ptr, nbr, bptr, nchunk):
    """(hptr (M+1,) int64, hmid (M,) int64, hnbr (E',) int32) from the tissue list (see above)."""
    m = ptr.shape[0] - 1
    size = max(1, (m + nchunk - 1) // nchunk)
    cnt_a = np.empty(m, np.int64)
    cnt_b = np.empty(m, np.int64)
    _split_counts(ptr, nbr, size, cnt_a, cnt_b)
    hptr = np.zeros(m + 1, np.int64)
    np.cumsum(cnt_a + cnt_b, out=hptr[1:])
    hmid = hptr[:-1] + cnt_a
    hnbr = np.empty(int(hptr[-1]), np.int32)
    _split_fill(ptr, nbr, bptr, size, hptr, hmid, hnbr)
    return hptr, hmid, hnbr
