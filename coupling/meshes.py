"""Structured hexahedral meshes in dolfinx vertex order, for tests and benchmarks (NumPy).

The FE model builds its own meshes (fe_models); these generators make the same kind of
mesh without importing it.
"""
from __future__ import annotations

import numpy as np


def _hex_cells(n0: int, n1: int, n2: int, node_index) -> np.ndarray:
    """(n0·n1·n2, 8) connectivity: local vertex k = i + 2j + 4l → node_index(a+i, b+j, c+l)."""
    a, b, c = np.meshgrid(np.arange(n0), np.arange(n1), np.arange(n2), indexing="ij")
    a, b, c = a.ravel(), b.ravel(), c.ravel()
    cols = [node_index(a + (k & 1), b + ((k >> 1) & 1), c + ((k >> 2) & 1)) for k in range(8)]
    return np.stack(cols, axis=1).astype(np.int64)


def box_hex_mesh(lower, upper, shape):
    """Axis-aligned box split into shape = (n_x, n_y, n_z) cuboids.

    → nodes ((n_x+1)(n_y+1)(n_z+1), 3) mm, cells (n_x n_y n_z, 8) (ξ0 ∥ x, ξ1 ∥ y, ξ2 ∥ z)."""
    n = [int(s) for s in shape]
    axes = [np.linspace(lower[d], upper[d], n[d] + 1) for d in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    nodes = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    cells = _hex_cells(n[0], n[1], n[2], lambda i, j, k: (i * (n[1] + 1) + j) * (n[2] + 1) + k)
    return nodes, cells


def tube_hex_mesh(length: float, inner_radius: float, outer_radius: float, n_r: int, n_theta: int, n_x: int,
                  sector: float = 2 * np.pi):
    """Straight tube along x, x ∈ [0, length], r ∈ [inner, outer] mm, θ ∈ [0, sector].

    Annular-sector hexahedra with straight edges (non-affine: trapezoids in the (y,z) plane),
    ξ0 ∥ x, ξ1 ∥ r, ξ2 ∥ θ (a right-handed map). A full circle (sector = 2π) is periodic in θ
    without a seam. → nodes (N,3) mm, cells (n_x n_r n_theta, 8)."""
    full = np.isclose(sector, 2 * np.pi)
    n_t_nodes = n_theta if full else n_theta + 1
    x = np.linspace(0.0, length, n_x + 1)
    r = np.linspace(inner_radius, outer_radius, n_r + 1)
    t = np.arange(n_t_nodes) * (sector / n_theta)
    X, R, T = np.meshgrid(x, r, t, indexing="ij")
    nodes = np.stack([X.ravel(), (R * np.cos(T)).ravel(), (R * np.sin(T)).ravel()], axis=1)

    def idx(i, j, k):
        return (i * (n_r + 1) + j) * n_t_nodes + (k % n_t_nodes)

    cells = _hex_cells(n_x, n_r, n_theta, idx)
    return nodes, cells


def paper_tube_mesh():
    """The paper's vessel at the default FE resolution: 8 (r) × 64 (θ) × 36 (x) hexahedra,
    L 4.5 mm, radii 1.26–2.32 mm. → nodes (21312,3), cells (18432,8)."""
    return tube_hex_mesh(4.5, 1.26, 2.32, n_r=8, n_theta=64, n_x=36)
