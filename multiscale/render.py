"""Off-screen 3D pictures of a run: the deformed FE wall coloured by circumferential Cauchy
stress (paper Fig. 3) and the agents coloured by their circumferential virial stress (paper
Fig. 4), rendered with pyvista without a display.

Both pictures share the camera, the colour map and the colour range (`shared_range`), so
they can be compared by eye. VTK draws the 3D scene only; the title, the caption and the
colour bar are matplotlib's (VTK's scalar bar aborts the process once dolfinx is loaded:
its label-format check fails in std::regex). For a full circumference the quarter y > 0, z > 0 facing the
camera is cut away, so that the wall thickness shows on the two cut faces. Agents are drawn
as spheres of their radius in screen pixels (parallel projection); more than
`MAX_AGENTS_DRAWN` agents are subsampled at random (a fixed seed) for the picture.
"""
from __future__ import annotations

import os
import time

import matplotlib.pyplot as plt
import numpy as np
import pyvista as pv
from fe_models.mesh import DOLFINX_TO_VTK_HEX
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize

from .atomic import save_figure

pv.OFF_SCREEN = True
if not os.environ.get("DISPLAY"):
    # without an X server VTK would try X first and warn; its EGL window renders headless
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

#: picture size (width, height) in pixels
WINDOW_SIZE = (1600, 900)
#: at most this many agents are drawn (a random subset beyond that; said in the caption)
MAX_AGENTS_DRAWN = 100_000
#: the colour range covers the FE cells and this central percentile range of the agents
AGENT_PERCENTILES = (5.0, 95.0)
COLOUR_MAP = "viridis"
#: where the 3D scene and the colour bar sit (fractions of the picture from its lower left
#: corner): x, y, width, height
SCENE_BOX = (0.0, 0.05, 0.84, 0.88)
SCALAR_BAR_BOX = (0.87, 0.12, 0.025, 0.76)
DPI = 100
#: unit vector from the focal point to the camera, and the picture's up direction
VIEW_DIRECTION = np.array([0.55, 0.62, 0.56])
VIEW_UP = (0.0, -0.55, 0.83)


def shared_range(fe_values: np.ndarray, ab_values: np.ndarray) -> tuple[float, float]:
    """Colour range (MPa) for both pictures: the FE cells' full range widened to the agents'
    `AGENT_PERCENTILES` range (the virial of single agents scatters far beyond the FE's)."""
    fe = np.asarray(fe_values, float)
    ab = np.asarray(ab_values, float)
    lo, hi = float(fe.min()), float(fe.max())
    if ab.size:
        p_lo, p_hi = np.percentile(ab, AGENT_PERCENTILES)
        lo, hi = min(lo, float(p_lo)), max(hi, float(p_hi))
    if hi <= lo:
        hi = lo + 1e-12
    return lo, hi


def _cut_away(points: np.ndarray) -> np.ndarray:
    """(P,) bool: the points that stay when the quarter y > 0, z > 0 is cut away."""
    return ~((points[:, 1] > 0) & (points[:, 2] > 0))


def _plotter(bounds_points: np.ndarray) -> tuple[pv.Plotter, float]:
    """A plotter of the picture's 3D part with the shared camera on the deformed wall
    (points (P,3) mm); returns it and the pixels per mm of its parallel projection."""
    size = (round(SCENE_BOX[2] * WINDOW_SIZE[0]), round(SCENE_BOX[3] * WINDOW_SIZE[1]))
    pl = pv.Plotter(off_screen=True, window_size=list(size))
    pl.set_background("white")
    lo, hi = bounds_points.min(axis=0), bounds_points.max(axis=0)
    centre = 0.5 * (lo + hi)
    extent = float(np.linalg.norm(hi - lo))
    pl.enable_parallel_projection()
    pl.camera.focal_point = tuple(centre)
    pl.camera.position = tuple(centre + 3.0 * extent * VIEW_DIRECTION)
    pl.camera.up = VIEW_UP
    pl.camera.parallel_scale = 0.33 * extent
    return pl, size[1] / (2.0 * pl.camera.parallel_scale)


def _finish(pl: pv.Plotter, path, title: str, caption: str, label: str, clim: tuple[float, float]) -> None:
    """Compose the 3D scene with title, caption and colour bar (``label``, range ``clim``
    MPa) into the PNG ``path`` of WINDOW_SIZE pixels."""
    pl.add_axes(color="black")
    scene = pl.screenshot(return_img=True)
    pl.close()
    fig = plt.figure(figsize=(WINDOW_SIZE[0] / DPI, WINDOW_SIZE[1] / DPI), dpi=DPI)
    ax = fig.add_axes(SCENE_BOX)
    ax.imshow(scene)
    ax.set_axis_off()
    bar = fig.colorbar(ScalarMappable(Normalize(*clim), COLOUR_MAP), cax=fig.add_axes(SCALAR_BAR_BOX))
    bar.set_label(label, fontsize=14)
    bar.ax.tick_params(labelsize=12)
    fig.text(0.01, 0.965, title, fontsize=17, va="center")
    shared = (f"colour range shared by the FE and AB pictures (FE cells and the agents' "
              f"{AGENT_PERCENTILES[0]:g}-{AGENT_PERCENTILES[1]:g} % range)")
    fig.text(0.01, 0.03, f"{caption}\n{shared}", fontsize=11, va="center")
    save_figure(fig, path, dpi=DPI)


def render_fe_stress(path, nodes: np.ndarray, cells: np.ndarray, displacement: np.ndarray,
                     circumferential: np.ndarray, clim: tuple[float, float], title: str,
                     cut_away: bool = True) -> float:
    """PNG of the deformed FE wall coloured by circumferential Cauchy stress (paper Fig. 3).

    nodes (N,3) mm reference coordinates, cells (E,8) hexahedra in dolfinx vertex order,
    displacement (N,3) mm, circumferential (E,) MPa per cell, clim the colour range (MPa).
    Returns the seconds it took."""
    t0 = time.perf_counter()
    deformed = np.asarray(nodes, float) + np.asarray(displacement, float)
    cells = np.asarray(cells, np.int64)
    keep = _cut_away(deformed[cells].mean(axis=1)) if cut_away else np.ones(len(cells), bool)
    grid = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: cells[keep][:, DOLFINX_TO_VTK_HEX]}, deformed)
    label = "circumferential Cauchy stress (MPa)"
    grid.cell_data[label] = np.asarray(circumferential, float)[keep]
    pl, _ = _plotter(deformed)
    pl.add_mesh(grid, scalars=label, cmap=COLOUR_MAP, clim=clim, show_edges=True, edge_color="#404040",
                line_width=0.5, ambient=0.3, show_scalar_bar=False)
    caption = (f"FE: {len(cells)} hexahedra, deformed (last load step)"
               + ("; the quarter y > 0, z > 0 cut away" if cut_away else ""))
    _finish(pl, path, title, caption, label, clim)
    return time.perf_counter() - t0


def render_agent_stress(path, positions: np.ndarray, radius: np.ndarray, circumferential: np.ndarray,
                        clim: tuple[float, float], title: str, cut_away: bool = True,
                        frame_points: np.ndarray | None = None) -> float:
    """PNG of the agents coloured by their circumferential virial stress (paper Fig. 4).

    positions (M,3) mm, radius (M,) mm, circumferential (M,) MPa, clim the colour range
    (MPa); frame_points (P,3) mm sets the camera (the deformed FE nodes, for the same view as
    `render_fe_stress`; default the agents). Returns the seconds it took."""
    t0 = time.perf_counter()
    positions = np.asarray(positions, float)
    keep = np.flatnonzero(_cut_away(positions)) if cut_away else np.arange(len(positions))
    shown = len(keep)
    if shown > MAX_AGENTS_DRAWN:
        keep = np.sort(np.random.default_rng(0).choice(keep, MAX_AGENTS_DRAWN, replace=False))
    label = "circumferential virial stress (MPa)"
    cloud = pv.PolyData(positions[keep])
    cloud.point_data[label] = np.asarray(circumferential, float)[keep]
    pl, px_per_mm = _plotter(positions if frame_points is None else np.asarray(frame_points, float))
    diameter_px = max(2.0, 2.0 * float(np.median(radius)) * px_per_mm)
    pl.add_mesh(cloud, scalars=label, cmap=COLOUR_MAP, clim=clim, render_points_as_spheres=True,
                point_size=diameter_px, ambient=0.3, show_scalar_bar=False)
    caption = (f"AB: {len(positions):,} agents" + (", quarter y > 0, z > 0 cut away" if cut_away else "")
               + (f"; {len(keep):,} of the {shown:,} in view drawn (random subset)" if len(keep) < shown else "")
               + f"; spheres of the agent radius {float(np.median(radius)):.3g} mm")
    _finish(pl, path, title, caption, label, clim)
    return time.perf_counter() - t0
