"""Plain-NumPy reference for :func:`coupling.locate` (brute force over all cells).

Every (point, cell) pair whose cell bounding box holds the point is inverted by a
vectorised Newton iteration (numpy.linalg.solve); among the cells whose ξ lies in
[−xi_tol, 1+xi_tol]³ the one with the smallest violation (distance of ξ outside [0,1]³, max
norm, 0 up to XI_ROUNDOFF) wins, ties to the lowest index. Memory O(M·E): for tests on
small meshes only.
"""
from __future__ import annotations

import numpy as np

from .locate_kernels import XI_ROUNDOFF
from .trilinear import jacobian, map_to_physical


def locate_reference(nodes: np.ndarray, cells: np.ndarray, points: np.ndarray, xi_tol: float = 1e-10,
                     box_pad: float = 1e-9, iterations: int = 40):
    """Same contract as :func:`coupling.locate`: → (cell (M,) int64, xi (M,3))."""
    nodes = np.asarray(nodes, float)
    cells = np.asarray(cells, np.int64)
    points = np.asarray(points, float)
    cn = nodes[cells]
    lo = cn.min(axis=1)
    hi = cn.max(axis=1)
    pad = box_pad * np.ptp(nodes, axis=0).max()
    lo = lo - pad
    hi = hi + pad
    inbox = ((points[:, None, :] >= lo[None]) & (points[:, None, :] <= hi[None])).all(axis=2)  # (M,E)
    pm, pe = np.nonzero(inbox)
    xi = np.full((pm.size, 3), 0.5)
    X = cn[pe]
    P = points[pm]
    for _ in range(iterations):
        r = map_to_physical(X, xi) - P
        J = jacobian(X, xi)
        step = np.linalg.solve(J, r[:, :, None])[:, :, 0]
        xi = np.clip(xi - step, -1.0, 2.0)
    resid = np.linalg.norm(map_to_physical(X, xi) - P, axis=1)
    size = np.ptp(X, axis=1).max(axis=1)
    ok = (resid <= 1e-9 * size) & ((xi >= -xi_tol) & (xi <= 1 + xi_tol)).all(axis=1)
    cell = np.full(points.shape[0], -1, dtype=np.int64)
    out = np.full((points.shape[0], 3), np.nan)
    violation = np.maximum(0.0, np.maximum(-xi, xi - 1.0).max(axis=1))
    violation[violation <= XI_ROUNDOFF] = 0.0
    # per point: the smallest violation, then the lowest cell index
    pm_ok, pe_ok, xi_ok, v_ok = pm[ok], pe[ok], xi[ok], violation[ok]
    order = np.lexsort((pe_ok, v_ok, pm_ok))
    pm_ok, pe_ok, xi_ok = pm_ok[order], pe_ok[order], xi_ok[order]
    first = np.unique(pm_ok, return_index=True)[1]
    cell[pm_ok[first]] = pe_ok[first]
    out[pm_ok[first]] = np.clip(xi_ok[first], 0.0, 1.0)
    return cell, out
