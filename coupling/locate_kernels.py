"""Numba kernels for point location in trilinear hexahedra (dolfinx vertex order).

* :func:`count_bins` / :func:`fill_bins`: a uniform background grid whose bins list the
  cells whose (slightly inflated) bounding box overlaps them, in ascending cell index.
* :func:`locate_kernel`: for every point, the candidate cell whose Newton inverse ξ lies
  farthest inside [−tol, 1+tol]³ (the lowest index among those inside [0,1]³ up to
  round-off; ξ then clipped to [0,1]³), else cell −1.

The plain-NumPy reference is :mod:`coupling.locate_reference`.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

NEWTON_MAX_ITERATIONS = 40
NEWTON_STEP_TOL = 1e-13
#: Newton iterates are kept inside [−XI_CLAMP, 1+XI_CLAMP]³ so that points outside a
#: cell cannot send the iteration far from it.
XI_CLAMP = 1.0
#: a ξ this close to [0,1]³ (max norm) counts as inside: Newton's round-off on a shared face
XI_ROUNDOFF = 1e-13


@njit(cache=True)
def _bin_range(lo, hi, origin, inv_h, nb, out):
    """Bin index ranges [out[0..2], out[3..5]] covering the box [lo, hi] (3,) mm, clamped to
    the grid; out (6,) int64."""
    for d in range(3):
        a = int(np.floor((lo[d] - origin[d]) * inv_h[d]))
        b = int(np.floor((hi[d] - origin[d]) * inv_h[d]))
        if a < 0:
            a = 0
        if b > nb[d] - 1:
            b = nb[d] - 1
        out[d] = a
        out[3 + d] = b


@njit(cache=True)
def _scan_bins(box_lo, box_hi, origin, inv_h, nb, fill, items):
    """For every cell e (ascending) and every bin b its box overlaps: items[fill[b]] = e
    (when items is not empty), then fill[b] += 1. fill (n_bins,) int64, items (K,) int64."""
    write = items.shape[0] > 0
    r = np.empty(6, dtype=np.int64)
    for e in range(box_lo.shape[0]):
        _bin_range(box_lo[e], box_hi[e], origin, inv_h, nb, r)
        for i in range(r[0], r[3] + 1):
            for j in range(r[1], r[4] + 1):
                for k in range(r[2], r[5] + 1):
                    b = (i * nb[1] + j) * nb[2] + k
                    if write:
                        items[fill[b]] = e
                    fill[b] += 1


@njit(cache=True)
def count_bins(box_lo, box_hi, origin, inv_h, nb):
    """Number of cells listed in every bin. box_lo/hi (E,3) mm → counts (nb0·nb1·nb2,) int64."""
    counts = np.zeros(nb[0] * nb[1] * nb[2], dtype=np.int64)
    _scan_bins(box_lo, box_hi, origin, inv_h, nb, counts, np.empty(0, dtype=np.int64))
    return counts


@njit(cache=True)
def fill_bins(box_lo, box_hi, origin, inv_h, nb, ptr):
    """Cell lists of every bin (CSR with offsets ``ptr`` (n_bins+1,)), each in ascending cell
    index. → items (ptr[-1],) int64."""
    fill = ptr[:-1].copy()
    items = np.empty(ptr[-1], dtype=np.int64)
    _scan_bins(box_lo, box_hi, origin, inv_h, nb, fill, items)
    return items


@njit(cache=True, inline="always")
def _factor(bit, t):
    """One factor of a trilinear shape function and its derivative along that axis:
    (t, 1) for vertex bit 1, (1 − t, −1) for bit 0."""
    if bit:
        return t, 1.0
    return 1.0 - t, -1.0


@njit(cache=True)
def newton_inverse(nodes, cell_nodes, px, py, pz):
    """Solve x(ξ) = p for one hexahedron by Newton from the centre.

    nodes (N,3) mm, cell_nodes (8,) node indices in dolfinx order, p mm. Returns
    (converged, ξ0, ξ1, ξ2); converged when the Newton step fell below NEWTON_STEP_TOL."""
    a = 0.5
    b = 0.5
    c = 0.5
    for _ in range(NEWTON_MAX_ITERATIONS):
        fx = 0.0
        fy = 0.0
        fz = 0.0
        j00 = 0.0
        j01 = 0.0
        j02 = 0.0
        j10 = 0.0
        j11 = 0.0
        j12 = 0.0
        j20 = 0.0
        j21 = 0.0
        j22 = 0.0
        for k in range(8):
            na, da = _factor(k & 1, a)
            nb_, db = _factor((k >> 1) & 1, b)
            nc, dc = _factor((k >> 2) & 1, c)
            w = na * nb_ * nc
            ga = da * nb_ * nc
            gb = na * db * nc
            gc = na * nb_ * dc
            n = cell_nodes[k]
            X = nodes[n, 0]
            Y = nodes[n, 1]
            Z = nodes[n, 2]
            fx += w * X
            fy += w * Y
            fz += w * Z
            j00 += ga * X
            j01 += gb * X
            j02 += gc * X
            j10 += ga * Y
            j11 += gb * Y
            j12 += gc * Y
            j20 += ga * Z
            j21 += gb * Z
            j22 += gc * Z
        rx = fx - px
        ry = fy - py
        rz = fz - pz
        c00 = j11 * j22 - j12 * j21
        c01 = j02 * j21 - j01 * j22
        c02 = j01 * j12 - j02 * j11
        c10 = j12 * j20 - j10 * j22
        c11 = j00 * j22 - j02 * j20
        c12 = j02 * j10 - j00 * j12
        c20 = j10 * j21 - j11 * j20
        c21 = j01 * j20 - j00 * j21
        c22 = j00 * j11 - j01 * j10
        det = j00 * c00 + j01 * c10 + j02 * c20
        if det == 0.0 or not np.isfinite(det):
            return False, a, b, c
        da_ = (c00 * rx + c01 * ry + c02 * rz) / det
        db_ = (c10 * rx + c11 * ry + c12 * rz) / det
        dc_ = (c20 * rx + c21 * ry + c22 * rz) / det
        a -= da_
        b -= db_
        c -= dc_
        a = min(max(a, -XI_CLAMP), 1.0 + XI_CLAMP)
        b = min(max(b, -XI_CLAMP), 1.0 + XI_CLAMP)
        c = min(max(c, -XI_CLAMP), 1.0 + XI_CLAMP)
        if max(abs(da_), abs(db_), abs(dc_)) < NEWTON_STEP_TOL:
            return True, a, b, c
    return False, a, b, c


@njit(cache=True, inline="always")
def xi_violation(a, b, c):
    """How far ξ = (a, b, c) lies outside [0,1]³ (max norm; 0 inside)."""
    return max(0.0, -a, a - 1.0, -b, b - 1.0, -c, c - 1.0)


@njit(cache=True, parallel=True)
def locate_kernel(nodes, cells, box_lo, box_hi, origin, inv_h, nb, ptr, items, points, xi_tol, cell_out, xi_out):
    """Locate every point (M,3) mm: cell_out (M,) int64 (−1 when outside), xi_out (M,3).

    nodes (N,3) mm, cells (E,8); box_lo/box_hi (E,3) mm, origin (3,) mm, inv_h (3,) 1/mm and
    nb (3,) int describe the background grid, ptr (n_bins+1,) / items its CSR cell lists
    (:func:`count_bins`, :func:`fill_bins`); xi_tol is the tolerance in ξ.

    Candidates are the cells of the point's bin, in ascending index; among those whose
    bounding box holds the point and whose converged Newton inverse lies in
    [−xi_tol, 1+xi_tol]³, the one whose ξ lies farthest inside wins: the first whose
    violation (distance of ξ outside [0,1]³, max norm) is at most XI_ROUNDOFF, else the one
    with the smallest violation (ties: lowest cell index). So a point on a shared face,
    edge or node goes to the lowest-index cell holding it, and a point just inside a cell
    goes to that cell rather than to a lower-index neighbour it lies just outside of. ξ is
    clipped to [0,1]³."""
    M = points.shape[0]
    for m in prange(M):
        px = points[m, 0]
        py = points[m, 1]
        pz = points[m, 2]
        cell_out[m] = -1
        xi_out[m, 0] = np.nan
        xi_out[m, 1] = np.nan
        xi_out[m, 2] = np.nan
        # clamp to the grid (in floating point, before the integer conversion): a point
        # beyond the grid fails every bounding-box test below
        fi = min(max((px - origin[0]) * inv_h[0], 0.0), nb[0] - 1.0)
        fj = min(max((py - origin[1]) * inv_h[1], 0.0), nb[1] - 1.0)
        fk = min(max((pz - origin[2]) * inv_h[2], 0.0), nb[2] - 1.0)
        bi = int(fi)
        bj = int(fj)
        bk = int(fk)
        b = (bi * nb[1] + bj) * nb[2] + bk
        best = xi_tol + 1.0  # violation of the best candidate so far (none yet)
        for q in range(ptr[b], ptr[b + 1]):
            e = items[q]
            if (px < box_lo[e, 0] or px > box_hi[e, 0] or py < box_lo[e, 1] or py > box_hi[e, 1]
                    or pz < box_lo[e, 2] or pz > box_hi[e, 2]):
                continue
            ok, a, bb, c = newton_inverse(nodes, cells[e], px, py, pz)
            if not ok:
                continue
            v = xi_violation(a, bb, c)
            if v <= XI_ROUNDOFF:
                v = 0.0
            if v <= xi_tol and v < best:
                best = v
                cell_out[m] = e
                xi_out[m, 0] = min(max(a, 0.0), 1.0)
                xi_out[m, 1] = min(max(bb, 0.0), 1.0)
                xi_out[m, 2] = min(max(c, 0.0), 1.0)
                if v == 0.0:
                    break
