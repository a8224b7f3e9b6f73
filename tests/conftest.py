"""Fixtures shared by the test files: small agent clusters, small hex meshes (a distorted box
and a tube) and the exact FE history of the coarse scene.

Each mesh/cluster fixture returns the function that makes it, so a test asks for the
variant it needs (``cluster(n=60, spread=0.2)``, ``distorted_box(seed=2)``) and every file
builds them the same way.

Markers: ``slow`` (longer than a few seconds, or an end-to-end run): ``make check`` =
``pytest -m "not slow"`` leaves them out; ``make test`` (CI) runs everything. ``mpi``: runs a
subprocess under mpirun.
"""
import numpy as np
import pytest

from coupling.meshes import box_hex_mesh, tube_hex_mesh
from multiscale.exact_history import exact_tube_history
from multiscale.scene import load_scene


def _cluster(n=250, seed=3, box=0.12, r=0.015, spread=0.0):
    """n agents uniformly at random in a cube of edge ``box`` mm (overlaps included), radii
    r (1 + spread U(-1, 1)) mm. Returns positions (n,3) mm and radii (n,) mm."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, box, (n, 3))
    rad = r * (1 + spread * rng.uniform(-1, 1, n))
    return p, rad


def _distorted_box(seed=0, shape=(4, 3, 5), amplitude=0.25):
    """Box hex mesh (4 x 3 x 5 mm) with every node moved randomly by up to ``amplitude`` x
    the spacing: the faces become non-planar, the maps non-affine. Returns (nodes, cells)."""
    nodes, cells = box_hex_mesh((0, 0, 0), (4.0, 3.0, 5.0), shape)
    rng = np.random.default_rng(seed)
    return nodes + rng.uniform(-amplitude, amplitude, nodes.shape), cells


def _small_tube():
    """The paper's tube cross-section (radii 1.26-2.32 mm), 2 mm long, 3 x 12 x 4 hexes."""
    return tube_hex_mesh(2.0, 1.26, 2.32, n_r=3, n_theta=12, n_x=4)


@pytest.fixture(scope="session")
def cluster():
    return _cluster


@pytest.fixture(scope="session")
def distorted_box():
    return _distorted_box


@pytest.fixture(scope="session")
def small_tube():
    return _small_tube


@pytest.fixture(scope="session")
def coarse_exact_scene():
    """The coarse scene with agents of 0.12 mm (a few hundred) and short equilibrations."""
    return load_scene("coarse", ["agents.radius_mm=0.12", "coupling.max_iterations=3000",
                                 "output.items=['summary','fe_history','bins','table','agents_h5']"])


@pytest.fixture(scope="session")
def coarse_exact_history(coarse_exact_scene):
    """The exact (semi-analytic) FE history of the coarse scene's tube: no FE solve."""
    s = coarse_exact_scene
    g, m = s["geometry"], s["mesh"]
    return exact_tube_history([0.0354], g["length_mm"], g["inner_radius_mm"], g["outer_radius_mm"],
                              s["loading"]["pressure_kpa"] * 1e-3, s["loading"]["ends"],
                              n_radial=m["n_radial"], n_circumferential=m["n_circumferential"],
                              n_axial=m["n_axial"], load_steps=s["loading"]["load_steps"])
