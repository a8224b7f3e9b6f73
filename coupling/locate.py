"""Locate points in a hexahedral FE mesh: containing cell and reference coordinates ξ.

Cells are linear hexahedra in dolfinx's tensor-product vertex order (local vertex
k = i + 2j + 4l at ξ = (i, j, l)); ξ ∈ [0,1]³ is found by Newton inversion of the
trilinear map, so curved (non-affine) cells such as annular sectors of a tube are exact.

Search: a uniform background grid of cell bounding boxes (bin size = median cell extent per
axis) gives the candidate cells of a point in ascending cell index; a Numba kernel inverts
them in turn and keeps the first whose ξ is in [0,1]³ up to round-off (1e-13), else the one
whose ξ lies least outside [0,1]³ within xi_tol (ties: lowest index). Points on shared
faces, edges and nodes therefore go to the lowest-index cell holding them (deterministic),
a point just inside a cell (within xi_tol of a face shared with a lower-index cell) to that
cell, with ξ clipped to [0,1]³. Points outside every cell get cell −1.

Policy for points just outside (e.g. agents seeded on the boundary of a faceted tube):
:meth:`CellLocator.snap` projects each of them onto the nearest cell (closest point of the
cell, ξ ∈ [0,1]³) when it lies within ``snap_tolerance`` mm, and leaves it at −1 otherwise;
:func:`require_inside` raises a CouplingError describing the points still outside.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import CouplingError
from .locate_kernels import count_bins, fill_bins, locate_kernel
from .mesh_checks import as_cells, as_nodes, as_points, check_cell_geometry
from .trilinear import jacobian, map_to_physical

#: default tolerance in ξ for "on the cell" (faces, edges, nodes)
XI_TOL = 1e-10


class CellLocator:
    """Reusable point locator for one hex mesh.

    nodes (N,3) mm, cells (E,8) int (dolfinx vertex order). The mesh is validated (shapes,
    index range, distinct nodes, Jacobian sign at vertices and centre, see
    :func:`coupling.mesh_checks.check_cell_geometry`) and the background grid built once.
    """

    def __init__(self, nodes, cells, *, xi_tol: float = XI_TOL, orientation: str = "consistent",
                 max_bins_per_cell: float = 8.0):
        self.nodes = as_nodes(nodes)
        self.cells = as_cells(cells, self.nodes.shape[0])
        if not (0.0 <= xi_tol <= 1e-3):
            raise CouplingError(f"xi_tol must be in [0, 1e-3] (a tolerance in reference coordinates), got {xi_tol}")
        self.xi_tol = float(xi_tol)
        check_cell_geometry(self.nodes, self.cells, orientation)
        cn = self.nodes[self.cells]
        lo = cn.min(axis=1)
        hi = cn.max(axis=1)
        ext = hi - lo
        pad = (max(1e-6, 4 * self.xi_tol) * ext.max(axis=1))[:, None]
        self.box_lo = np.ascontiguousarray(lo - pad)
        self.box_hi = np.ascontiguousarray(hi + pad)
        self.origin = self.box_lo.min(axis=0)
        span = self.box_hi.max(axis=0) - self.origin
        h = np.maximum(np.median(ext, axis=0), 1e-12 * span.max())
        nb = np.maximum(1, np.ceil(span / h)).astype(np.int64)
        cap = max_bins_per_cell * self.cells.shape[0] + 64
        if np.prod(nb.astype(float)) > cap:
            h = h * (np.prod(nb.astype(float)) / cap) ** (1 / 3)
            nb = np.maximum(1, np.ceil(span / h)).astype(np.int64)
        self.n_bins = nb
        self.inv_h = nb / span
        counts = count_bins(self.box_lo, self.box_hi, self.origin, self.inv_h, nb)
        self.bin_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.bin_items = fill_bins(self.box_lo, self.box_hi, self.origin, self.inv_h, nb, self.bin_ptr)
        self._centre_tree = None

    @property
    def n_cells(self) -> int:
        return self.cells.shape[0]

    def locate(self, points):
        """points (M,3) mm → (cell (M,) int64, −1 outside; xi (M,3) in [0,1]³, NaN outside)."""
        pts = as_points(points)
        M = pts.shape[0]
        cell = np.empty(M, dtype=np.int64)
        xi = np.empty((M, 3))
        if M:
            locate_kernel(self.nodes, self.cells, self.box_lo, self.box_hi, self.origin, self.inv_h,
                          self.n_bins, self.bin_ptr, self.bin_items, pts, self.xi_tol, cell, xi)
        return cell, xi

    def snap(self, points, cell, xi, snap_tolerance: float, candidates: int = 8):
        """Project points with cell −1 onto the nearest cell when within snap_tolerance (mm).

        For every outside point the ``candidates`` cells with the nearest centres are tried;
        for each, the closest point of the cell (ξ ∈ [0,1]³, projected Gauss–Newton on
        |x(ξ) − p|²) is found; the nearest wins (ties: lowest cell index). Returns new
        (cell, xi, distance (M,) mm); distance is 0 for points that were inside, and the
        distance to the nearest cell for points left at −1 (farther than snap_tolerance).
        """
        pts = as_points(points)
        if not (np.isfinite(snap_tolerance) and snap_tolerance >= 0):
            raise CouplingError(f"snap_tolerance must be a non-negative distance in mm, got {snap_tolerance}")
        cell = np.array(cell, dtype=np.int64, copy=True)
        xi = np.array(xi, dtype=float, copy=True)
        dist = np.zeros(pts.shape[0])
        out = np.flatnonzero(cell < 0)
        if out.size == 0:
            return cell, xi, dist
        if self._centre_tree is None:
            self._centre_tree = cKDTree(self.nodes[self.cells].mean(axis=1))
        k = min(candidates, self.n_cells)
        _, cand = self._centre_tree.query(pts[out], k=k)
        cand = np.asarray(cand).reshape(out.size, k)
        P = np.repeat(pts[out], k, axis=0)
        E = cand.reshape(-1)
        X = self.nodes[self.cells[E]]
        s, d = _closest_point(X, P)
        d = d.reshape(out.size, k)
        s = s.reshape(out.size, k, 3)
        # nearest, ties to the lowest cell index
        best = np.empty(out.size, dtype=np.int64)
        for r in range(out.size):
            o = np.lexsort((cand[r], d[r]))
            best[r] = o[0]
        rows = np.arange(out.size)
        dbest = d[rows, best]
        dist[out] = dbest
        ok = dbest <= snap_tolerance
        cell[out[ok]] = cand[rows, best][ok]
        xi[out[ok]] = s[rows, best][ok]
        return cell, xi, dist


def _closest_point(X: np.ndarray, P: np.ndarray, iterations: int = 20):
    """Closest point of trilinear cells to points. X (K,8,3), P (K,3) → (ξ (K,3) in [0,1]³, distance (K,))."""
    xi = np.full((P.shape[0], 3), 0.5)
    for _ in range(iterations):
        r = map_to_physical(X, xi) - P
        J = jacobian(X, xi)
        g = np.einsum("kda,kd->ka", J, r)
        H = np.einsum("kda,kdb->kab", J, J)
        active = ((xi <= 0.0) & (g > 0)) | ((xi >= 1.0) & (g < 0))
        g = np.where(active, 0.0, g)
        mask = ~active
        H = H * mask[:, :, None] * mask[:, None, :] + np.eye(3)[None] * active[:, :, None]
        step = np.linalg.solve(H, g[:, :, None])[:, :, 0]
        xi = np.clip(xi - step, 0.0, 1.0)
    d = np.linalg.norm(map_to_physical(X, xi) - P, axis=1)
    return xi, d


def locate(nodes, cells, points, *, xi_tol: float = XI_TOL, orientation: str = "consistent"):
    """Containing cell and reference coordinates of points in a hex mesh.

    nodes (N,3) mm; cells (E,8) int, dolfinx tensor-product vertex order; points (M,3) mm.
    Returns cell (M,) int64 (−1 for a point outside every cell; on shared faces/edges/nodes
    the lowest cell index) and xi (M,3) ∈ [0,1]³ (NaN where cell is −1), with
    x(ξ) = Σ_k N_k(ξ) nodes[cells[cell, k]] = point. Raises CouplingError for malformed input
    and for degenerate or inverted cells (naming the cell).
    """
    return CellLocator(nodes, cells, xi_tol=xi_tol, orientation=orientation).locate(points)


def require_inside(cell, points, what: str = "points", locator: CellLocator | None = None) -> None:
    """Raise CouplingError when any point has cell −1 (outside every FE cell).

    The message gives how many, the first few indices and coordinates, and, when a locator is
    given, the mesh's bounding box; it suggests a ``snap_tolerance`` for points just outside.
    """
    cell = np.asarray(cell)
    bad = np.flatnonzero(cell < 0)
    if bad.size == 0:
        return
    pts = np.asarray(points, float)
    first = ", ".join(f"#{i} at ({pts[i,0]:.4g}, {pts[i,1]:.4g}, {pts[i,2]:.4g})" for i in bad[:3])
    box = ""
    if locator is not None:
        lo = locator.nodes.min(axis=0)
        hi = locator.nodes.max(axis=0)
        box = f"; FE mesh bounding box ({lo[0]:.4g}, {lo[1]:.4g}, {lo[2]:.4g})..({hi[0]:.4g}, {hi[1]:.4g}, {hi[2]:.4g}) mm"
    if bad.size == cell.size:
        raise CouplingError(
            f"the FE mesh and the {what} do not overlap: all {cell.size} lie outside every FE cell ({first}{box}); "
            "check that both use the same reference geometry and units (mm)"
        )
    raise CouplingError(
        f"{bad.size} of {cell.size} {what} lie outside every FE cell ({first}{box}); "
        "seed them inside the FE mesh or pass a snap_tolerance (mm) to project points just outside onto the nearest cell"
    )
