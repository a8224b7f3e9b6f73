"""Trilinear hexahedron map in dolfinx's (tensor-product) vertex order, plain NumPy.

Local vertex k = i + 2j + 4l sits at reference coordinates ξ = (i, j, l) ∈ {0,1}³, i.e.
(0,0,0), (1,0,0), (0,1,0), (1,1,0), (0,0,1), (1,0,1), (0,1,1), (1,1,1). The shape function of
vertex k is N_k(ξ) = n_i(ξ0) n_j(ξ1) n_l(ξ2) with n_0(t) = 1 − t, n_1(t) = t.

These functions are the reference the Numba kernels are tested against.
"""
from __future__ import annotations

import numpy as np

#: (8,3) int: reference coordinates of the 8 vertices, row k = (i, j, l), k = i + 2j + 4l.
VERTEX_XI = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], dtype=np.int64)


def shape_functions(xi: np.ndarray) -> np.ndarray:
    """Trilinear shape functions. xi (M,3) → (M,8) weights N_k(ξ), k in dolfinx order.

    Computed as (n_i(ξ0) · n_j(ξ1)) · n_l(ξ2), the same order of products as the kernels.
    """
    xi = np.asarray(xi, dtype=np.float64)
    one = [1.0 - xi, xi]  # one[b][:, axis] = n_b(ξ_axis)
    w = np.empty((xi.shape[0], 8))
    for k in range(8):
        i, j, l = VERTEX_XI[k]
        w[:, k] = one[i][:, 0] * one[j][:, 1] * one[l][:, 2]
    return w


def shape_gradients(xi: np.ndarray) -> np.ndarray:
    """∂N_k/∂ξ_a. xi (M,3) → (M,8,3)."""
    xi = np.asarray(xi, dtype=np.float64)
    n = [1.0 - xi, xi]
    d = [-np.ones_like(xi), np.ones_like(xi)]
    g = np.empty((xi.shape[0], 8, 3))
    for k in range(8):
        i, j, l = VERTEX_XI[k]
        g[:, k, 0] = d[i][:, 0] * n[j][:, 1] * n[l][:, 2]
        g[:, k, 1] = n[i][:, 0] * d[j][:, 1] * n[l][:, 2]
        g[:, k, 2] = n[i][:, 0] * n[j][:, 1] * d[l][:, 2]
    return g


def map_to_physical(cell_nodes: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """x(ξ) = Σ_k N_k(ξ) X_k. cell_nodes (M,8,3) mm, xi (M,3) → (M,3) mm."""
    return np.einsum("mk,mkd->md", shape_functions(xi), cell_nodes)


def jacobian(cell_nodes: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """J[m, d, a] = ∂x_d/∂ξ_a. cell_nodes (M,8,3), xi (M,3) → (M,3,3) mm."""
    return np.einsum("mka,mkd->mda", shape_gradients(xi), cell_nodes)
