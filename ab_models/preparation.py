"""Preparing a seeded tissue: resolve the Poisson-disc overlaps before any bond exists.

A Poisson-disc sample at the paper's density has min distance < 2 R, so neighbouring
spheres overlap. Relaxing them with Hertz repulsion alone, inside fixed walls of mirror-image
agents (`wall_points`), gives an overlap-free packing that still fills its domain; bonds made
afterwards with rest length "initial" then start without pre-tension, so the tissue's
reference state is stress-free (up to the residual-force tolerance).
"""
from __future__ import annotations

import numpy as np

from .dynamics import equilibrate
from .errors import ABInputError
from .forcefield import ForceField
from .symmetry import make_mirrored_tissue
from .tissue import make_tissue


def box_mirror_walls(points: np.ndarray, lower, upper, depth: float) -> np.ndarray:
    """Mirror images (G,3) across the six faces of the box [lower, upper] (mm) of the points
    within `depth` mm of each face; points exactly on a face have no image."""
    lo = np.asarray(lower, float)
    up = np.asarray(upper, float)
    images = []
    for axis in range(3):
        for plane, near in ((lo[axis], points[:, axis] < lo[axis] + depth),
                            (up[axis], points[:, axis] > up[axis] - depth)):
            p = points[near].copy()
            p[:, axis] = 2 * plane - p[:, axis]
            keep = np.abs(p[:, axis] - points[near, axis]) > 1e-12 * max(depth, 1.0)
            images.append(p[keep])
    return np.concatenate(images) if images else np.empty((0, 3))


def relax_overlaps(points: np.ndarray, radius: float, walls: np.ndarray, B: float = 0.2,
                   tol: float = 1e-2, max_iterations: int = 20000, progress: bool = False,
                   planes=(), image_depth: float | None = None):
    """Relax points (M,3) mm by Hertz repulsion alone with `walls` (G,3) held fixed.

    planes: symmetry planes ``(axis, c)`` (``ab_models.symmetry``) across which the points
    within ``image_depth`` mm (default 3 radius) get mirror images that move with them,
    so the points slide along the plane without a wall or free surface there.
    Returns (relaxed points (M,3) in the input order, EquilibrationReport).
    """
    points = np.asarray(points, float)
    walls = np.asarray(walls, float).reshape(-1, 3)
    if not radius > 0:
        raise ABInputError(f"relax_overlaps: radius must be > 0 mm, got {radius!r}")
    both = np.concatenate([points, walls])
    if planes:
        depth = 3.0 * radius if image_depth is None else float(image_depth)
        tissue = make_mirrored_tissue(both, float(radius), planes, depth,
                                      image_of=np.arange(len(both)) < len(points), cutoff=1.0,
                                      rest_length="initial")
    else:
        tissue = make_tissue(both, np.full(len(both), float(radius)), cutoff=1.0, rest_length="initial")
    n = tissue.n_real
    real = np.arange(tissue.n_agents) < n
    is_wall = (tissue.order >= len(points)) & real
    if planes:
        tissue.mobile[is_wall] = False  # images and on-plane axes are already immobile
    else:
        tissue.mobile[:] = ~is_wall[:, None]
    report = equilibrate(tissue, ForceField(np.zeros(6), B=B), tol=tol,
                         max_iterations=max_iterations, progress=progress)
    moved = real & ~is_wall
    out = np.empty_like(points)
    out[tissue.order[moved]] = tissue.positions[moved]
    return out, report
