"""Cylindrical components of Cartesian stress tensors about the vessel axis (x).

The one implementation in the project: the FE history reader derives the FE cells'
components with it, and the analysis rotates the agents' virial stresses with it.
"""
from __future__ import annotations

import numpy as np


def cylindrical_components(points: np.ndarray, tensors: np.ndarray) -> np.ndarray:
    """Circumferential, radial and axial normal components of symmetric tensors.

    points: (P,3) mm, positions (axis x, theta = atan2(z, y)); tensors: (P,3,3) Cartesian,
    e.g. stress in MPa. Returns (P,3) in the tensors' unit, columns (t_theta_theta, t_rr,
    t_xx). Points on the axis (r = 0) have no defined theta/r direction: ValueError.
    """
    points = np.asarray(points, dtype=float)
    tensors = np.asarray(tensors, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or tensors.shape != (points.shape[0], 3, 3):
        raise ValueError(f"cylindrical_components: points (P,3) and tensors (P,3,3) expected, "
                         f"got {points.shape} and {tensors.shape}")
    r = np.hypot(points[:, 1], points[:, 2])
    if np.any(r <= 0):
        raise ValueError("cylindrical_components: a point lies on the vessel axis (r = 0)")
    e_r = np.zeros_like(points)
    e_r[:, 1] = points[:, 1] / r
    e_r[:, 2] = points[:, 2] / r
    e_t = np.zeros_like(points)
    e_t[:, 1] = -points[:, 2] / r
    e_t[:, 2] = points[:, 1] / r
    out = np.empty((points.shape[0], 3))
    out[:, 0] = np.einsum("pi,pij,pj->p", e_t, tensors, e_t)
    out[:, 1] = np.einsum("pi,pij,pj->p", e_r, tensors, e_r)
    out[:, 2] = tensors[:, 0, 0]
    return out
