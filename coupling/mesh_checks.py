"""Validation of FE hex meshes and point sets handed to the coupling (plain NumPy)."""
from __future__ import annotations

import numpy as np

from .errors import CouplingError
from .trilinear import VERTEX_XI, jacobian

#: A cell whose smallest corner Jacobian determinant is below this fraction of its
#: bounding-box volume is treated as degenerate.
DEGENERATE_RELATIVE_JACOBIAN = 1e-10


def as_nodes(nodes) -> np.ndarray:
    """Check FE node coordinates: (N,3) finite floats, mm. Returns a C-contiguous float64 copy."""
    try:
        arr = np.ascontiguousarray(nodes, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CouplingError(f"nodes must be an (N,3) array of floats (mm), got {type(nodes).__name__}: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 8:
        raise CouplingError(f"nodes must have shape (N,3) with N >= 8, got {arr.shape}; pass the FE node coordinates in mm")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise CouplingError(f"nodes must be finite; node {bad} is {arr[bad].tolist()}")
    return arr


def as_cells(cells, n_nodes: int) -> np.ndarray:
    """Check hex connectivity: (E,8) integers in [0, n_nodes), 8 distinct nodes a cell.
    Returns a C-contiguous int64 copy."""
    arr = np.asarray(cells)
    if arr.ndim != 2 or arr.shape[1] != 8 or arr.shape[0] < 1:
        raise CouplingError(f"cells must have shape (E,8) (linear hexahedra, dolfinx vertex order), got {arr.shape}")
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise CouplingError(f"cells must hold integer node indices, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.int64)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= n_nodes:
        e = int(np.flatnonzero(((arr < 0) | (arr >= n_nodes)).any(axis=1))[0])
        raise CouplingError(
            f"cell {e} refers to node indices {arr[e].tolist()} outside [0, {n_nodes}) (there are {n_nodes} nodes); "
            "cells must index into nodes"
        )
    s = np.sort(arr, axis=1)
    dup = (s[:, 1:] == s[:, :-1]).any(axis=1)
    if dup.any():
        e = int(np.flatnonzero(dup)[0])
        raise CouplingError(f"cell {e} repeats a node ({arr[e].tolist()}): degenerate hexahedron; every cell needs 8 distinct nodes")
    return arr


def as_points(points, name: str = "points") -> np.ndarray:
    """Check a point set: (M,3) finite floats, mm. Returns a C-contiguous float64 copy."""
    try:
        arr = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CouplingError(f"{name} must be an (M,3) array of floats (mm): {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CouplingError(f"{name} must have shape (M,3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise CouplingError(f"{name} must be finite; {name}[{bad}] is {arr[bad].tolist()}")
    return arr


def corner_jacobians(nodes: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """det ∂x/∂ξ at the 8 vertices and the centre of every cell. → (E,9) mm³."""
    cell_nodes = nodes[cells]  # (E,8,3)
    E = cells.shape[0]
    out = np.empty((E, 9))
    pts = np.vstack([VERTEX_XI.astype(float), [[0.5, 0.5, 0.5]]])
    for q, xi in enumerate(pts):
        J = jacobian(cell_nodes, np.broadcast_to(xi, (E, 3)))
        out[:, q] = np.linalg.det(J)
    return out


def check_cell_geometry(nodes: np.ndarray, cells: np.ndarray, orientation: str = "consistent") -> None:
    """Raise CouplingError naming the first degenerate or inverted hexahedron.

    A cell is degenerate (or tangled) when the Jacobian determinant of its trilinear map,
    taken at its 8 vertices and its centre, vanishes or changes sign there. With
    ``orientation="consistent"`` (default) a cell whose orientation (sign of the Jacobian)
    is opposite to the majority of the mesh is reported as inverted; with ``"any"`` mirrored
    cells are accepted (interpolation does not care about orientation); with ``"positive"``
    every cell must have a positive Jacobian (right-handed in dolfinx order).
    """
    det = corner_jacobians(nodes, cells)
    ext = np.ptp(nodes[cells], axis=1)  # (E,3)
    scale = np.prod(np.maximum(ext, 1e-300), axis=1) * DEGENERATE_RELATIVE_JACOBIAN
    pos = (det > scale[:, None]).all(axis=1)
    neg = (det < -scale[:, None]).all(axis=1)
    bad = ~(pos | neg)
    if bad.any():
        e = int(np.flatnonzero(bad)[0])
        raise CouplingError(
            f"cell {e} is degenerate or tangled: its Jacobian determinant at the vertices/centre ranges "
            f"{det[e].min():.3g}..{det[e].max():.3g} mm^3 (must keep one strict sign); "
            f"check its node order (dolfinx tensor-product order) and coordinates {cells[e].tolist()}"
        )
    if orientation == "consistent":
        n_pos = int(pos.sum())
        if 0 < n_pos < cells.shape[0]:
            minority = neg if n_pos >= cells.shape[0] - n_pos else pos
            e = int(np.flatnonzero(minority)[0])
            raise CouplingError(
                f"cell {e} is inverted (non-positive Jacobian relative to the other {max(n_pos, cells.shape[0]-n_pos)} cells): "
                "its vertices are in mirrored order; use dolfinx's tensor-product vertex order consistently "
                "(or pass orientation='any')"
            )
    elif orientation == "positive":
        if not pos.all():
            e = int(np.flatnonzero(~pos)[0])
            raise CouplingError(
                f"cell {e} is inverted (negative Jacobian determinant, {det[e].max():.3g} mm^3 at most): "
                "its vertices are in mirrored order; use dolfinx's tensor-product vertex order with a right-handed map"
            )
    elif orientation != "any":
        raise CouplingError(f"orientation must be 'consistent', 'positive' or 'any', got {orientation!r}")
