"""The vessel wall a scene models: every shape-specific question the pipeline asks.

The FE mesh (``mesh.file`` accepts any hex mesh) says where the FE cells are; the geometry
says what the wall *is*: which points lie in it (the seeding's inside-test), its reference
and deformed volume, which agents form its lumen and outer surface layers, the mirror-image
walls that keep a relaxing tissue inside it, its symmetry planes and, per point, its wall
layer. The pipeline asks these questions through `WallGeometry` only, so a new wall (a
layered tube with per-layer radii and tags, a stented vessel) is a new class here and a
branch in `geometry_from_scene`, with no change to the pipeline.

Conventions: the vessel axis is the x axis; points are (M,3) arrays in mm; a symmetry plane
is ``(axis, c)``, the plane x_axis = c (``ab_models.symmetry``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from ab_models.symmetry import image_specs

Plane = tuple[int, float]


@runtime_checkable
class WallGeometry(Protocol):
    """What the pipeline needs to know about the modelled wall (all lengths in mm)."""

    def inside(self, points: np.ndarray, planes: list[Plane] = (), band: float = 0.0) -> np.ndarray:
        """(M,) bool: the points in the wall, or within ``band`` beyond one of the symmetry
        ``planes`` (the seeding samples there and snaps those points onto the plane)."""

    def wall_volume(self) -> float:
        """Reference volume (mm^3) of the modelled wall (of the sector, for a sector)."""

    def deformed_wall_volume(self, history) -> float:
        """Volume (mm^3) of the modelled wall at the last step of ``history``
        (a ``coupling.FEHistory``)."""

    def near_lumen(self, points: np.ndarray, depth: float) -> np.ndarray:
        """(M,) bool: points closer than ``depth`` to the lumen surface (inside the wall)."""

    def near_outer(self, points: np.ndarray, depth: float) -> np.ndarray:
        """(M,) bool: points closer than ``depth`` to the outer surface (inside the wall)."""

    def surface_layer(self, points: np.ndarray, depth: float) -> np.ndarray:
        """(M,) bool: points within ``depth`` of any free surface of the wall (held in place
        while a pre-tensioned tissue settles)."""

    def lumen_offset(self, points: np.ndarray, history) -> np.ndarray:
        """(M,3) mm: the vector from each point to the lumen surface at the last step of
        ``history``, along the surface normal (where the lumen pressure acts)."""

    def symmetry_planes(self, mirror_ends: bool = False) -> list[Plane]:
        """The planes across which agents are mirrored; with ``mirror_ends`` also the end
        planes of the modelled segment."""

    def mirror_walls(self, points: np.ndarray, depth: float, planes: list[Plane] = ()) -> np.ndarray:
        """(G,3) mirror images of the ``points`` within ``depth`` of the wall's surfaces,
        reflected across them: fixed walls as dense as the tissue."""

    def layer_of(self, points: np.ndarray) -> np.ndarray:
        """(M,) int8 wall-layer tag of each point (0 for a single-layer wall)."""


@dataclass(frozen=True)
class TubeGeometry:
    """A straight circular tube along x: the annulus inner_radius <= r <= outer_radius,
    x_range[0] <= x <= x_range[1] (mm), the full circumference or the quarter sector
    y >= 0, z >= 0 (``quarter``), whose cut planes y = 0 and z = 0 are symmetry planes.
    One wall layer (tag 0)."""

    inner_radius: float
    outer_radius: float
    x_range: tuple[float, float]
    quarter: bool = False

    @property
    def length(self) -> float:
        return float(self.x_range[1] - self.x_range[0])

    @property
    def _sector_fraction(self) -> float:
        return 0.25 if self.quarter else 1.0

    def inside(self, points, planes=(), band=0.0):
        r = np.hypot(points[:, 1], points[:, 2])
        ok = (r >= self.inner_radius) & (r <= self.outer_radius)
        if self.quarter:
            ok &= (points[:, 1] >= -band) & (points[:, 2] >= -band)
        if planes:  # the sampling box is padded then; without planes the box bounds x itself
            mirrored = {c for axis, c in planes if axis == 0}
            x0, x1 = self.x_range
            lo = x0 - (band if float(x0) in mirrored else 0.0)
            hi = x1 + (band if float(x1) in mirrored else 0.0)
            ok &= (points[:, 0] >= lo) & (points[:, 0] <= hi)
        return ok

    def wall_volume(self):
        v = math.pi * (self.outer_radius ** 2 - self.inner_radius ** 2) * self.length
        return v * self._sector_fraction

    def deformed_wall_volume(self, history):
        """From the FE surfaces' radii at the last step and the deformed axial extent."""
        deformed = history.nodes + history.displacement[-1]
        length = float(deformed[:, 0].max() - deformed[:, 0].min())
        v = math.pi * (history.outer_radius_mm[-1] ** 2 - history.inner_radius_mm[-1] ** 2) * length
        return v * self._sector_fraction

    def near_lumen(self, points, depth):
        return np.hypot(points[:, 1], points[:, 2]) < self.inner_radius + depth

    def near_outer(self, points, depth):
        return np.hypot(points[:, 1], points[:, 2]) > self.outer_radius - depth

    def lumen_offset(self, points, history):
        """Radially to the FE's mean deformed lumen radius."""
        r = np.hypot(points[:, 1], points[:, 2])
        out = np.zeros_like(points, dtype=float)
        scale = (float(history.inner_radius_mm[-1]) - r) / r
        out[:, 1] = points[:, 1] * scale
        out[:, 2] = points[:, 2] * scale
        return out

    def surface_layer(self, points, depth):
        """Lumen, outer surface and the points' own axial end faces."""
        x = points[:, 0]
        return (self.near_lumen(points, depth) | self.near_outer(points, depth)
                | (x < x.min() + depth) | (x > x.max() - depth))

    def symmetry_planes(self, mirror_ends=False):
        planes = [(1, 0.0), (2, 0.0)] if self.quarter else []
        if mirror_ends:
            planes += [(0, float(self.x_range[0])), (0, float(self.x_range[1]))]
        return planes

    def mirror_walls(self, points, depth, planes=()):
        """Radial reflections across the lumen and outer cylinders, x reflections across
        the end planes that are not symmetry planes. With symmetry ``planes`` the walls are
        made from the points and their images across the planes, so the walls continue
        across a cut plane."""
        if planes:
            src, sign, offset = image_specs(points, planes, depth)
            points = np.concatenate([points, sign * points[src] + offset])
        mirrored_x = {c for axis, c in planes if axis == 0}
        r = np.hypot(points[:, 1], points[:, 2])
        ghosts, sources = [], []
        for surface, near in ((self.inner_radius, r < self.inner_radius + depth),
                              (self.outer_radius, r > self.outer_radius - depth)):
            p = points[near].copy()
            scale = (2 * surface - r[near]) / r[near]
            p[:, 1] *= scale
            p[:, 2] *= scale
            ghosts.append(p)
            sources.append(points[near])
        x0, x1 = self.x_range
        for plane, near in ((x0, points[:, 0] < x0 + depth), (x1, points[:, 0] > x1 - depth)):
            if float(plane) in mirrored_x:
                continue
            p = points[near].copy()
            p[:, 0] = 2 * plane - p[:, 0]
            ghosts.append(p)
            sources.append(points[near])
        ghosts = np.concatenate(ghosts)
        # a point exactly on a surface would coincide with its own image
        keep = np.linalg.norm(ghosts - np.concatenate(sources), axis=1) > 1e-9 * depth
        return ghosts[keep]

    def layer_of(self, points):
        return np.zeros(len(points), np.int8)


def geometry_from_scene(scene: dict, x_range: tuple[float, float] | None = None) -> WallGeometry:
    """The wall of ``scene``'s [geometry] section. ``x_range`` (mm): the axial extent of the
    FE mesh the run uses (default 0 .. geometry.length_mm, the structured tube's)."""
    g = scene["geometry"]
    if x_range is None:
        x_range = (0.0, float(g["length_mm"]))
    return TubeGeometry(inner_radius=float(g["inner_radius_mm"]), outer_radius=float(g["outer_radius_mm"]),
                        x_range=(float(x_range[0]), float(x_range[1])), quarter=g["sector"] == "quarter")


#: the paper's vessel: agents of radius 0.015 mm in the media tube Ri 1.26, Ro 2.32, L 4.5 mm
PAPER_AGENTS = 1_767_269
PAPER_WALL_VOLUME_MM3 = math.pi * (2.32**2 - 1.26**2) * 4.5


def expected_agents(scene: dict) -> int:
    """Agents the scene's wall holds at the paper's density scaled by (0.015 mm / radius)^3."""
    density = PAPER_AGENTS / PAPER_WALL_VOLUME_MM3 * (0.015 / scene["agents"]["radius_mm"]) ** 3
    return int(round(density * geometry_from_scene(scene).wall_volume()))
