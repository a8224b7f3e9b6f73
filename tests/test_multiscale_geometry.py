"""multiscale.geometry: the tube wall's inside-test, volumes, surface layers, mirror walls and
symmetry planes, checked against expectations written out here."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from multiscale.geometry import TubeGeometry, WallGeometry, expected_agents, geometry_from_scene
from multiscale.scene import load_scene

RI, RO, L = 1.0, 2.0, 3.0


def points_at(x, r, theta):
    x, r, theta = np.broadcast_arrays(np.asarray(x, float), np.asarray(r, float), np.asarray(theta, float))
    return np.column_stack([x, r * np.cos(theta), r * np.sin(theta)])


def test_scene_factory_gives_a_tube_that_meets_the_interface():
    full = geometry_from_scene(load_scene("default"))
    quarter = geometry_from_scene(load_scene("quarter"))
    assert isinstance(full, WallGeometry) and isinstance(quarter, WallGeometry)
    assert full == TubeGeometry(1.26, 2.32, (0.0, 4.5), quarter=False)
    assert quarter.quarter and quarter.x_range == (0.0, 4.5)
    assert geometry_from_scene(load_scene("default"), (1.0, 2.0)).x_range == (1.0, 2.0)


def test_volumes_full_and_quarter():
    full = TubeGeometry(RI, RO, (0.0, L))
    quarter = TubeGeometry(RI, RO, (0.0, L), quarter=True)
    assert full.wall_volume() == pytest.approx(math.pi * (RO**2 - RI**2) * L)
    assert quarter.wall_volume() == pytest.approx(full.wall_volume() / 4)
    # deformed: radii of the last step, axial extent of the deformed nodes
    nodes = np.array([[0.0, 0, 0], [L, 0, 0]])
    history = SimpleNamespace(nodes=nodes, displacement=np.array([np.zeros((2, 3)), [[0.0, 0, 0], [0.3, 0, 0]]]),
                              inner_radius_mm=np.array([RI, 1.1]), outer_radius_mm=np.array([RO, 2.05]))
    expected = math.pi * (2.05**2 - 1.1**2) * (L + 0.3)
    assert full.deformed_wall_volume(history) == pytest.approx(expected)
    assert quarter.deformed_wall_volume(history) == pytest.approx(expected / 4)


def test_expected_agents_scales_with_the_radius_cubed():
    scene = load_scene("default")
    n = expected_agents(scene)
    assert n > 0
    half = load_scene("default", [f"agents.radius_mm={scene['agents']['radius_mm'] * 2}"])
    assert expected_agents(half) == pytest.approx(n / 8, rel=1e-4)
    assert expected_agents(load_scene("paper_quarter")) == pytest.approx(expected_agents(load_scene("paper_fixed")) / 4,
                                                                   rel=1e-4)


def test_inside_annulus_sector_and_bands_beyond_symmetry_planes():
    full = TubeGeometry(RI, RO, (0.0, L))
    p = points_at([1.0, 1.0, 1.0, 1.0], [0.99, 1.0, 2.0, 2.01], 0.3)
    assert full.inside(p).tolist() == [False, True, True, False]
    # without planes the axial ends are left to the sampling box
    assert full.inside(points_at([-1.0, L + 1], 1.5, 0.0)).all()
    quarter = TubeGeometry(RI, RO, (0.0, L), quarter=True)
    planes = quarter.symmetry_planes()
    assert planes == [(1, 0.0), (2, 0.0)]
    band = 0.05
    q = np.array([[1.0, 1.5, -0.04], [1.0, 1.5, -0.06], [1.0, -0.04, 1.5], [-0.01, 1.5, 0.1], [L + 0.01, 1.5, 0.1]])
    assert quarter.inside(q, planes, band).tolist() == [True, False, True, False, False]
    # mirrored ends are symmetry planes too: the band reaches beyond them
    mirrored = quarter.symmetry_planes(mirror_ends=True)
    assert mirrored == [(1, 0.0), (2, 0.0), (0, 0.0), (0, L)]
    assert quarter.inside(q, mirrored, band).tolist() == [True, False, True, True, True]


def test_surface_layers_and_layer_tags():
    g = TubeGeometry(RI, RO, (0.0, L))
    p = points_at([1.0, 1.0, 1.0, 0.0, 0.05, 0.2, L - 0.05], [1.05, 1.5, 1.95, 1.5, 1.5, 1.5, 1.5], 0.7)
    assert g.near_lumen(p, 0.1).tolist() == [True, False, False, False, False, False, False]
    assert g.near_outer(p, 0.1).tolist() == [False, False, True, False, False, False, False]
    # the surface layer also holds the agents within depth of their own axial end faces
    assert g.surface_layer(p, 0.1).tolist() == [True, False, True, True, True, False, True]
    assert g.layer_of(p).dtype == np.int8 and not g.layer_of(p).any()


def test_mirror_walls_reflect_across_cylinders_and_free_ends():
    g = TubeGeometry(RI, RO, (0.0, L))
    p = points_at([1.5, 1.5, 0.02], [1.05, 1.95, 1.5], [0.4, 1.0, 2.0])
    walls = g.mirror_walls(p, 0.1)
    expected = points_at([1.5, 1.5, -0.02], [0.95, 2.05, 1.5], [0.4, 1.0, 2.0])
    assert walls.shape == (3, 3)
    assert np.allclose(np.sort(walls, axis=0), np.sort(expected, axis=0))
    # an end plane that is a symmetry plane gets no wall
    assert len(g.mirror_walls(p, 0.1, [(0, 0.0), (0, L)])) == 2


def test_mirror_walls_continue_across_a_symmetry_plane():
    """Near the cut plane y = 0 of a quarter, a lumen agent's image across the plane is
    mirrored radially too, so the lumen wall has no gap at the cut."""
    g = TubeGeometry(RI, RO, (0.0, L), quarter=True)
    p = np.array([[1.5, 0.02, 1.05]])
    walls = g.mirror_walls(p, 0.1, g.symmetry_planes())
    r = np.hypot(walls[:, 1], walls[:, 2])
    assert len(walls) == 2 and np.allclose(r, 2 * RI - np.hypot(0.02, 1.05))
    assert sorted(np.sign(walls[:, 1])) == [-1.0, 1.0]
