"""The off-screen renders (multiscale.render): PNGs of the asked size, not blank, with the
colour bar where it is placed and the shared colour range."""
import matplotlib.pyplot as plt
import numpy as np
import pytest
import pyvista as pv
from fe_models.mesh import tube_arrays
from matplotlib import colormaps

from multiscale import render


def _colour_bar_column(image):
    """The pixels down the middle of the colour bar's coloured strip (top to bottom)."""
    h, w, _ = image.shape
    x, y, _, height = render.SCALAR_BAR_BOX
    top, bottom = 1.0 - (y + height), 1.0 - y  # image rows count from the top
    return image[int((top + 0.03) * h):int((bottom - 0.03) * h), int((x + 0.01) * w), :3]


def _check_picture(path):
    image = plt.imread(path)
    assert image.shape[:2] == (render.WINDOW_SIZE[1], render.WINDOW_SIZE[0])
    rgb = image[..., :3]
    assert rgb.std() > 0.05  # not blank
    assert np.mean(rgb.min(axis=2) < 0.9) > 0.05  # some of the picture is not background
    bar = _colour_bar_column(rgb)
    cmap = colormaps[render.COLOUR_MAP]
    assert np.abs(bar[0] - cmap(1.0)[:3]).max() < 0.1   # top: the high end of the colour map
    assert np.abs(bar[-1] - cmap(0.0)[:3]).max() < 0.1  # bottom: the low end
    assert len(np.unique(bar.round(2), axis=0)) > 50     # a gradient, not a flat patch


@pytest.fixture(scope="module")
def wall():
    """A coarse tube (hexes in dolfinx order) with a stress growing with radius, and agents
    filling the same annulus."""
    nodes, cells = tube_arrays(1.0, 1.26, 2.32, 2, 16, 4)
    centres = nodes[cells].mean(axis=1)
    fe = 0.01 + 0.01 * (np.hypot(centres[:, 1], centres[:, 2]) - 1.26)
    rng = np.random.default_rng(1)
    r, t = rng.uniform(1.3, 2.3, 3000), rng.uniform(0, 2 * np.pi, 3000)
    agents = np.column_stack([rng.uniform(0, 1.0, 3000), r * np.cos(t), r * np.sin(t)])
    ab = 0.01 + 0.01 * (r - 1.26) + rng.normal(0, 0.002, 3000)
    return nodes, cells, fe, agents, ab


@pytest.mark.slow
def test_fe_and_agent_renders_are_pictures_with_a_colour_bar(wall, tmp_path):
    nodes, cells, fe, agents, ab = wall
    clim = render.shared_range(fe, ab)
    seconds = render.render_fe_stress(tmp_path / "fe.png", nodes, cells, 0.05 * nodes, fe, clim, "FE")
    _check_picture(tmp_path / "fe.png")
    seconds += render.render_agent_stress(tmp_path / "ab.png", agents, np.full(len(agents), 0.05), ab, clim,
                                          "AB", frame_points=1.05 * nodes)
    _check_picture(tmp_path / "ab.png")
    assert seconds > 0


def test_shared_range_covers_the_fe_and_the_bulk_of_the_agents():
    fe = np.array([0.01, 0.02])
    ab = np.concatenate([np.linspace(0.0, 0.03, 101), [5.0]])  # one outlier agent
    lo, hi = render.shared_range(fe, ab)
    assert lo <= 0.01 and hi >= 0.02          # every FE cell inside
    assert hi < 1.0                           # the outlier does not set the range
    assert render.shared_range(np.array([1.0]), np.array([]))[1] > 1.0  # never empty


@pytest.mark.slow
def test_many_agents_are_subsampled_for_the_picture(wall, tmp_path, monkeypatch):
    nodes, cells, fe, agents, ab = wall
    monkeypatch.setattr(render, "MAX_AGENTS_DRAWN", 500)
    drawn, polydata = [], pv.PolyData

    def cloud(points):
        drawn.append(len(points))
        return polydata(points)

    monkeypatch.setattr(render.pv, "PolyData", cloud)
    render.render_agent_stress(tmp_path / "ab.png", agents, np.full(len(agents), 0.05), ab, (0.0, 0.03), "AB")
    _check_picture(tmp_path / "ab.png")
    assert drawn == [500]
