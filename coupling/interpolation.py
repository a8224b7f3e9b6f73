"""Trilinear interpolation operator W (points × FE nodes, 8 weights a row).

u(p) = Σ_k N_k(ξ(p)) U[cells[cell(p), k]]: exact for any field trilinear in ξ (in particular
any affine field of x on any hex mesh); for an axis-aligned cuboid it is the paper's
sevenfold linear interpolation (eq. 3).

* :func:`interpolation_operator` → scipy.sparse.csr_matrix (M,N), the public object.
* :func:`build_interpolation` → :class:`TrilinearInterpolation` holding W and the
  (cell, ξ) of every point, with a fast Numba :meth:`~TrilinearInterpolation.apply`.
* :func:`apply_operator` applies any such csr_matrix to (N,3) values with a Numba kernel.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import CouplingError
from .interpolation_kernels import apply_cell_xi3, apply_rows8
from .locate import XI_TOL, CellLocator, require_inside
from .mesh_checks import as_points
from .trilinear import shape_functions

OUTSIDE_POLICIES = ("raise", "snap")


@dataclass
class TrilinearInterpolation:
    """W and where every point sits.

    matrix: csr_matrix (M,N); cells (E,8) int64; cell (M,) int64; xi (M,3) ∈ [0,1]³;
    snap_distance (M,) mm: how far each point was projected onto its cell (0 for points
    inside a cell; a per-point result, not the ``snap_tolerance`` argument).
    """

    matrix: sp.csr_matrix
    cells: np.ndarray
    cell: np.ndarray
    xi: np.ndarray
    snap_distance: np.ndarray

    def __post_init__(self):
        # compact unsigned copies for the fast kernel (no negative-index checks, less traffic)
        small = self.matrix.shape[1] < 2**32 and self.cells.shape[0] < 2**32
        dtype = np.uint32 if small else np.uint64
        self._cells_u = np.ascontiguousarray(self.cells, dtype=dtype)
        self._cell_u = np.ascontiguousarray(self.cell, dtype=dtype)

    @property
    def shape(self) -> tuple[int, int]:
        """(M points, N FE nodes)."""
        return self.matrix.shape

    def apply(self, values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """W · values. values (N,) or (N,C) (e.g. nodal displacement mm) → (M,) or (M,C).

        Three columns: Numba, parallel over points, weights formed from (cell, ξ) on the fly;
        other column counts: scipy's ``matrix @ values``. Both equal ``matrix @ values``
        to rounding. out: optional C-contiguous float64 (M,C) buffer, returned."""
        v = np.asarray(values, dtype=np.float64)
        squeeze = v.ndim == 1
        v2 = np.ascontiguousarray(v.reshape(v.shape[0], -1))
        if v2.shape[0] != self.matrix.shape[1]:
            raise CouplingError(f"values have {v2.shape[0]} rows, the operator expects {self.matrix.shape[1]} FE nodes")
        if out is None:
            out = np.empty((self.cell.shape[0], v2.shape[1]))
        elif out.shape != (self.cell.shape[0], v2.shape[1]) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise CouplingError(f"out must be a C-contiguous float64 array of shape {(self.cell.shape[0], v2.shape[1])}")
        if v2.shape[1] == 3:
            apply_cell_xi3(self._cells_u, self._cell_u, self.xi, v2, out)
        else:  # any other column count: scipy's CSR product (same weights, same summation order)
            out[...] = self.matrix @ v2
        return out[:, 0] if squeeze else out


def _matrix(cells, cell, xi, n_nodes) -> sp.csr_matrix:
    M = cell.shape[0]
    data = shape_functions(xi).reshape(-1)
    indices = cells[cell].reshape(-1)
    indptr = np.arange(0, 8 * M + 1, 8, dtype=np.int64)
    return sp.csr_matrix((data, indices, indptr), shape=(M, n_nodes))


def build_interpolation(nodes, cells, points, *, outside: str = "raise", snap_tolerance: float | None = None,
                        xi_tol: float = XI_TOL, orientation: str = "consistent",
                        locator: CellLocator | None = None, what: str = "points",
                        **unexpected) -> TrilinearInterpolation:
    """Locate points (M,3) mm in the hex mesh (nodes (N,3) mm, cells (E,8) dolfinx order)
    and assemble W (M,N).

    outside="raise" (default): any point outside every cell raises CouplingError (naming how
    many and where), unless snap_tolerance (mm) is given, in which case points within that
    distance of a cell are first projected onto its nearest point. outside="snap" is the
    same with snap_tolerance required. A mesh and points that do not overlap always raise.
    locator: a :class:`CellLocator` of the same mesh to reuse (nodes, cells, xi_tol and
    orientation are then ignored); what: the name of the points in error messages.
    """
    _reject_unexpected(unexpected)
    if outside not in OUTSIDE_POLICIES:
        raise CouplingError(f"outside must be one of {OUTSIDE_POLICIES}, got {outside!r}")
    if outside == "snap" and snap_tolerance is None:
        raise CouplingError("outside='snap' needs snap_tolerance (mm), the largest distance a point may be projected")
    loc = locator if locator is not None else CellLocator(nodes, cells, xi_tol=xi_tol, orientation=orientation)
    pts = as_points(points, what)
    cell, xi = loc.locate(pts)
    dist = np.zeros(pts.shape[0])
    if snap_tolerance is not None and (cell < 0).any() and not (cell < 0).all():
        cell, xi, dist = loc.snap(pts, cell, xi, snap_tolerance)
    require_inside(cell, pts, what, loc)
    W = _matrix(loc.cells, cell, xi, loc.nodes.shape[0])
    return TrilinearInterpolation(W, loc.cells, cell, np.ascontiguousarray(xi), dist)


def _reject_unexpected(unexpected: dict) -> None:
    """TypeError for keyword arguments build_interpolation does not take (``snap_distance``,
    the old name of ``snap_tolerance``, says so)."""
    if not unexpected:
        return
    name = sorted(unexpected)[0]
    if name == "snap_distance":
        raise TypeError("build_interpolation() no longer takes snap_distance: pass the largest projection "
                        "distance (mm) as snap_tolerance=")
    raise TypeError(f"build_interpolation() got an unexpected keyword argument {name!r}")


def interpolation_operator(nodes, cells, points, **kwargs) -> sp.csr_matrix:
    """W (M,N) csr_matrix, 8 trilinear weights a row (rows sum to 1), so that
    ``W @ U`` (U (N,3) nodal displacement, mm) is the displacement at the points.

    Keyword arguments as :func:`build_interpolation` (outside policy, snap_tolerance, xi_tol,
    orientation). Points outside every cell raise CouplingError by default."""
    return build_interpolation(nodes, cells, points, **kwargs).matrix


def apply_operator(W: sp.csr_matrix, values: np.ndarray) -> np.ndarray:
    """W @ values with a Numba kernel when values is (N,3) and W has exactly 8 entries a row
    (as built here), scipy's product otherwise. values (N,) or (N,C) → (M,) or (M,C)."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape[0] != W.shape[1]:
        raise CouplingError(f"values have {v.shape[0]} rows, the operator expects {W.shape[1]} FE nodes")
    M = W.shape[0]
    W = W.tocsr() if not sp.isspmatrix_csr(W) else W
    if (v.ndim == 2 and v.shape[1] == 3 and W.nnz == 8 * M
            and np.array_equal(W.indptr, np.arange(0, 8 * M + 1, 8))):
        v2 = np.ascontiguousarray(v)
        out = np.empty((M, 3))
        apply_rows8(W.indices.reshape(M, 8), W.data.reshape(M, 8), v2, out)
        return out
    return np.asarray(W @ v)
