"""Mirror images across symmetry planes (ab_models.symmetry) and the quarter / slab scenes."""
import json
import subprocess
import sys

import numpy as np
import pytest

import ab_models
from ab_models.symmetry import image_depth, make_mirrored_tissue, real_agents
from multiscale.errors import SceneError
from multiscale.scene import load_scene

R = 0.03
CUT = 1.5
# y = 0 and x = 0.3 (offset) planes: single images and the corner image across both
PLANES = [(1, 0.0), (0, 0.3)]


def _block(seed=0, n_on_plane=1):
    """Poisson-disc agents in [0.3, 0.6] x [0, 0.3] x [0, 0.3] at least d/2 from the
    planes, plus agents exactly on the plane y = 0."""
    d = ab_models.default_min_distance(R)
    lo, up = np.array([0.3, 0.0, 0.0]), np.array([0.6, 0.3, 0.3])
    pts = ab_models.seed_poisson_disc(None, lo, up, d, seed=seed)
    pts = pts[(pts[:, 1] >= d / 2) & (pts[:, 0] >= 0.3 + d / 2)]
    rng = np.random.default_rng(seed)
    on = np.column_stack([rng.uniform(0.4, 0.5, n_on_plane), np.zeros(n_on_plane), rng.uniform(0.1, 0.2, n_on_plane)])
    far = np.min(np.linalg.norm(pts[:, None, :] - on[None], axis=2), axis=1) >= d
    return np.concatenate([pts[far], on])


def _mirrored(points, field=None):
    t = make_mirrored_tissue(points, R, PLANES, image_depth(R, CUT), cutoff=CUT, rest_length="initial")
    return t


def _check_images(t):
    im = t.images
    n = im.n_real
    np.testing.assert_array_equal(t.positions[n:], im.sign * t.positions[im.src] + im.offset)
    np.testing.assert_array_equal(t.positions[im.planar, im.planar_axis], im.planar_pos)


def _field():
    return ab_models.ForceField(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 50.0]), B=0.2, rest_length="initial")


def test_layout_of_a_mirrored_tissue():
    pts = _block()
    t = _mirrored(pts)
    im = t.images
    assert t.n_real == len(pts) and im.count > 0 and t.n_agents == len(pts) + im.count
    assert not t.mobile[t.n_real:].any() and t.mobile[:t.n_real].sum() == 3 * len(pts) - len(im.planar)
    assert set(map(tuple, np.unique(im.sign, axis=0))) == {(1, -1, 1), (-1, 1, 1), (-1, -1, 1)}
    # no bond between two images; every image has a bond to a real agent or is within reach
    row = np.repeat(np.arange(t.n_agents), np.diff(t.bond_ptr))
    assert not np.any((row >= t.n_real) & (t.bond_nbr >= t.n_real))
    np.testing.assert_array_equal(np.sort(t.order[:t.n_real]), np.arange(len(pts)))
    _check_images(t)
    real = real_agents(t)
    assert real.n_agents == len(pts) and real.bond_nbr.max() < len(pts)


def test_no_planes_is_make_tissue():
    pts = _block()
    a = make_mirrored_tissue(pts, R, [], 0.1, cutoff=CUT, rest_length="initial")
    b = ab_models.make_tissue(pts, R, cutoff=CUT, rest_length="initial")
    assert a.images is None
    for name in ("positions", "bond_ptr", "bond_nbr", "bond_rest", "order"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_images_follow_sources_in_equilibrate_and_follow_trajectory():
    pts = _block()
    t = _mirrored(pts)
    rng = np.random.default_rng(1)
    t.positions[:t.n_real] += rng.normal(0, 0.05 * R, (t.n_real, 3))
    t.positions[t.images.planar, 1] = 0.0
    t.invalidate()
    field = _field()
    for method in ("fire", "overdamped"):
        ab_models.equilibrate(t, field, tol=1e-9, max_iterations=30, method=method)
        _check_images(t)
    # a smooth increment on the real agents; the images' rows are ignored (set from sources)
    inc = np.zeros_like(t.positions)
    inc[:t.n_real] = 0.02 * (t.positions[:t.n_real] - [0.3, 0.0, 0.0]) * [0.0, 1.0, 0.5]
    inc[t.n_real:] = 123.0
    before = t.positions[:t.n_real].copy()
    ab_models.follow_trajectory(t, field, inc, substeps=3, relax_iterations=5)
    _check_images(t)
    assert np.abs(t.positions[:t.n_real] - before).max() > 0
    assert np.isfinite(t.positions).all() and np.abs(t.positions).max() < 1.0


def _full_configuration(real):
    """The explicit full configuration of real agents (n,3): each agent and its reflections
    across y = 0, x = 0.3 and both (an agent on y = 0 is its own y-image); real agents first."""
    off_plane = real[:, 1] != 0
    y_img = real[off_plane] * [1, -1, 1]
    x_img = real * [-1, 1, 1] + [0.6, 0, 0]
    xy_img = real[off_plane] * [-1, -1, 1] + [0.6, 0, 0]
    return np.concatenate([real, y_img, x_img, xy_img])


def test_agent_near_a_plane_feels_the_full_configuration():
    pts = _block(seed=3, n_on_plane=2)
    t = _mirrored(pts)
    rng = np.random.default_rng(2)
    # perturb the real agents (on-plane agents stay on y = 0), images follow
    t.positions[:t.n_real] += rng.normal(0, 0.1 * R, (t.n_real, 3))
    t.positions[t.images.planar, 1] = 0.0
    t.images.apply(t.positions)
    t.invalidate()
    field = _field()
    f_mirror = ab_models.tissue_forces(t, field)[:t.n_real]
    # the same state as an explicit full configuration with bonds of the same rest lengths:
    # build the full tissue on the reference positions, then move it to the perturbed state
    ref_full = _full_configuration(t.reference[:t.n_real])
    cur_full = _full_configuration(t.positions[:t.n_real])
    full = ab_models.make_tissue(ref_full, R, cutoff=CUT, rest_length="initial")
    full.positions[:] = cur_full[full.order]
    full.invalidate()
    f_full = np.empty_like(full.positions)
    f_full[full.order] = ab_models.tissue_forces(full, field)
    f_full = f_full[:t.n_real]
    scale = np.abs(f_full).max()
    assert scale > 0
    near = np.flatnonzero((t.positions[:t.n_real, 1] < 3 * R) | (t.positions[:t.n_real, 0] < 0.3 + 3 * R))
    assert len(near) > 10
    np.testing.assert_allclose(f_mirror, f_full, rtol=0, atol=1e-12 * scale)
    # on-plane agents: no force normal to their plane in the full configuration (symmetry)
    assert np.abs(f_full[t.images.planar, 1]).max() <= 1e-12 * scale


def test_relax_overlaps_with_planes_keeps_images_and_plane():
    pts = _block()
    out, rep = ab_models.relax_overlaps(pts, R, np.empty((0, 3)), planes=PLANES, image_depth=4 * R,
                                        max_iterations=200)
    assert out.shape == pts.shape and np.isfinite(out).all()
    on = pts[:, 1] == 0
    assert np.all(out[on, 1] == 0)
    assert out[:, 1].min() >= 0 and out[:, 0].min() >= 0.3


@pytest.mark.slow
def test_mirror_ends_needs_fixed_ends(tmp_path):
    with pytest.raises(SceneError, match="mirror_ends"):
        load_scene("coarse", ["coupling.mirror_ends=true", "loading.ends='free'"])
    load_scene("coarse", ["coupling.mirror_ends=true", "loading.ends='fixed'"])
    res = subprocess.run([sys.executable, "-m", "multiscale", "run", "slab", "--dry-run", "--out",
                          str(tmp_path / "x"), "--set", "loading.ends='free'"], capture_output=True, text=True)
    assert res.returncode == 2 and "mirror_ends" in res.stderr


def test_shipped_scenes():
    q = load_scene("quarter")
    d = load_scene("default")
    assert q["geometry"]["sector"] == "quarter" and q["mesh"] == d["mesh"]
    assert q["agents"] == d["agents"] and q["loading"] == d["loading"]
    s = load_scene("slab")
    assert s["coupling"]["mirror_ends"] and s["loading"]["ends"] == "fixed"
    assert s["geometry"]["length_mm"] == pytest.approx(0.64)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["quarter", "slab"])
def test_coarse_quarter_and_slab_run_end_to_end(tmp_path, case):
    over = (["geometry.sector='quarter'"] if case == "quarter" else
            ["coupling.mirror_ends=true", "geometry.length_mm=1.0", "mesh.n_axial=2"])
    cmd = [sys.executable, "-m", "multiscale", "run", "coarse", "--out", str(tmp_path / case), "--no-progress"]
    for o in over:
        cmd += ["--set", o]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    s = json.loads((tmp_path / case / "summary.json").read_text())
    assert s["ab"]["images"] > 0 and s["ab"]["image_bonds"] > 0 and s["ab"]["agents"] > 100
    assert s["ab"]["inner_radius_mm"] == pytest.approx(s["fe"]["inner_radius_mm"], abs=1e-9)
    assert abs(s["ab"]["outer_radius_mm"] - s["fe"]["outer_radius_mm"]) < 0.1
    assert s["stress"]["circumferential"]["ab_mean_mpa"] > 0
    assert s["ab"]["drive"]["converged"]


def test_agents_on_planes_count_by_their_share():
    """An agent on one plane is half inside the domain, on two planes a quarter: that is
    its weight in the volume per agent and in the bin averages."""
    from ab_models.symmetry import agent_share
    pts = _block(n_on_plane=3)
    corner = np.array([[0.3, 0.0, 0.25]])  # on y = 0 and on x = 0.3
    pts = np.concatenate([pts, corner])
    t = _mirrored(pts)
    w = agent_share(t)
    on = np.bincount(t.images.planar, minlength=t.n_real)
    assert on.max() == 2 and (on == 1).sum() == 3
    np.testing.assert_array_equal(w, 0.5 ** on)
    assert w.sum() == pytest.approx(len(pts) - 3 * 0.5 - 0.75)
    np.testing.assert_array_equal(agent_share(ab_models.make_tissue(pts, R, cutoff=CUT)), np.ones(len(pts)))


def test_paper_quarter_is_paper_fixed_on_a_quarter():
    q = load_scene("paper_quarter")
    f = load_scene("paper_fixed")
    assert q["geometry"]["sector"] == "quarter"
    for section in ("mesh", "agents", "loading", "coupling", "material", "analysis"):
        assert q[section] == f[section], section
