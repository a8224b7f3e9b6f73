"""drive_tissue on small tissues with fabricated FE histories: a homogeneous stretch of a
force-free tissue must land exactly on the affine map; a bonded tissue carried by a rigid
motion must end on the rigid map; lumen and end agents fixed as specified; bad input."""
import numpy as np
import pytest

ab_models = pytest.importorskip("ab_models")
if not hasattr(ab_models, "follow_trajectory"):
    pytest.skip("ab_models tissue API not available", allow_module_level=True)

from coupling import CouplingError, FEHistory, build_interpolation, drive_tissue, interpolation_operator, locate
from coupling.meshes import tube_hex_mesh

R = 0.015  # agent radius, mm
RI, RO, L = 0.30, 0.42, 0.24
MEDIA = [0.05, 0, 0, 0, 0, 180.0]  # ISR3D media bond coefficients, MPa


def tube():
    return tube_hex_mesh(L, RI, RO, n_r=2, n_theta=24, n_x=3)


def lattice_in_tube(nodes, cells, spacing):
    g = np.arange(-RO, RO + 1e-9, spacing)
    x = np.arange(spacing / 2, L, spacing)
    X, Y, Z = np.meshgrid(x, g, g, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    c, _ = locate(nodes, cells, p)
    return p[c >= 0]


def affine_history(nodes, cells, maps):
    """maps: list of (A (3,3), c (3,)) per load step after the reference; x = A X + c."""
    N = nodes.shape[0]
    S = len(maps) + 1
    disp = np.zeros((S, N, 3))
    for s, (A, c) in enumerate(maps, start=1):
        disp[s] = nodes @ A.T + c - nodes
    E = cells.shape[0]
    load = np.linspace(0, 1, S)
    return FEHistory(nodes=nodes, cells=cells, load=load, pressure_mpa=load * 0.013332, displacement=disp,
                     inner_radius_mm=np.full(S, RI), outer_radius_mm=np.full(S, RO), stress=np.zeros((E, 3, 3)),
                     stress_cylindrical=np.zeros((E, 3)), centre_deformed=nodes[cells].mean(axis=1))


def near_lumen(points, depth):
    """The test tube's lumen layer: r < RI + depth (mm)."""
    return np.hypot(points[:, 1], points[:, 2]) < RI + depth


def stretch(lx, lr):
    return np.diag([lx, lr, lr])


@pytest.mark.parametrize("ends", ["free", "fixed"])
def test_homogeneous_stretch_of_force_free_tissue_lands_on_affine_map(ends):
    nodes, cells = tube()
    pts = lattice_in_tube(nodes, cells, spacing=2.6 * R)  # no contacts, no bonds (cutoff 1.2 → 2.4 R)
    tissue = ab_models.make_tissue(pts, R)
    assert tissue.n_bonds == 0
    field = ab_models.ForceField(MEDIA)
    maps = [(stretch(1.01, 1.05), np.array([0.0, 0.001, 0])), (stretch(1.02, 1.12), np.array([0.0, 0.002, 0])),
            (stretch(1.03, 1.16), np.array([0.001, 0.003, -0.001]))]
    history = affine_history(nodes, cells, maps)
    W = interpolation_operator(nodes, cells, tissue.reference)
    rep = drive_tissue(tissue, field, history, W, ends=ends, near_lumen=near_lumen, progress=False)
    A, c = maps[-1]
    expected = tissue.reference @ A.T + c  # independent of W
    assert np.abs(tissue.positions - expected).max() < 1e-12
    assert rep.max_deviation_mm < 1e-12 and len(rep.steps) == 3
    r_ref = np.hypot(tissue.reference[:, 1], tissue.reference[:, 2])
    lumen = r_ref < RI + 2 * R
    assert rep.lumen_agents == lumen.sum() > 0
    assert not tissue.mobile[lumen].any() and tissue.mobile[~lumen].any()
    xr = tissue.reference[:, 0]
    end = ((xr <= 2 * R) | (xr >= L - 2 * R)) & ~lumen
    if ends == "fixed":
        assert end.any() and not tissue.mobile[end, 0].any() and tissue.mobile[end, 1:].all()
        assert rep.end_agents == ((xr <= 2 * R) | (xr >= L - 2 * R)).sum()
    else:
        assert tissue.mobile[end].all() and rep.end_agents == 0
    assert rep.converged


def rotation(angle, axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.slow
def test_bonded_tissue_carried_by_rigid_motion_ends_on_rigid_map():
    nodes, cells = tube()
    pts = lattice_in_tube(nodes, cells, spacing=2 * R)  # in contact: bonds at rest length 2R
    tissue = ab_models.make_tissue(pts, R)
    assert tissue.n_bonds > 2 * tissue.n_agents
    field = ab_models.ForceField(MEDIA)
    maps = [(rotation(0.05 * s, [1, 0.2, 0]), np.array([0.002 * s, 0.0, 0.001 * s])) for s in range(1, 5)]
    history = affine_history(nodes, cells, maps)
    interp = build_interpolation(nodes, cells, tissue.reference)
    rep = drive_tissue(tissue, field, history, interp, ends="fixed", near_lumen=near_lumen, tol=1e-6,
                       progress=False)
    A, c = maps[-1]
    expected = tissue.reference @ A.T + c
    lumen = ~tissue.mobile[:, 1]
    assert np.abs(tissue.positions[lumen] - expected[lumen]).max() < 1e-12  # exactly interpolated, fixed
    assert rep.converged
    # Equilibrium is the rigid image. The lattice at contact has no stiffness in compression
    # (one-sided bonds, Hertz force ~ overlap^1.5), so the force tolerance pins positions only
    # to a small fraction of an agent radius (measured ~1.2e-4 R here): require 1e-3 R.
    dev = np.linalg.norm(tissue.positions - expected, axis=1).max()
    assert dev < 1e-3 * R
    assert rep.final_max_deviation_mm == pytest.approx(dev, rel=1e-12)


@pytest.mark.slow
def test_stretched_bonded_tissue_follows_fe_and_lumen_is_exact():
    """A bonded tissue under a homogeneous stretch: the lumen agents are exactly at their
    FE positions, the interior stays near the affine map (the free outer surface relaxes)."""
    nodes, cells = tube()
    pts = lattice_in_tube(nodes, cells, spacing=2 * R)
    tissue = ab_models.make_tissue(pts, R)
    field = ab_models.ForceField(MEDIA)
    maps = [(stretch(1.0, 1.0 + 0.02 * s), np.zeros(3)) for s in range(1, 4)]
    history = affine_history(nodes, cells, maps)
    W = interpolation_operator(nodes, cells, tissue.reference)
    rep = drive_tissue(tissue, field, history, W, ends="fixed", near_lumen=near_lumen, progress=False)
    expected = tissue.reference @ maps[-1][0].T
    lumen = ~tissue.mobile[:, 1]
    assert np.abs(tissue.positions[lumen] - expected[lumen]).max() < 1e-12
    assert rep.converged and np.isfinite(rep.final_max_deviation_mm)
    # no agent moves farther from its FE position than the radial stretch displacement itself
    assert rep.final_max_radial_deviation_mm < 0.06 * RO


def test_on_step_sees_every_load_step_once_the_last_after_equilibration():
    """on_step(step, pressure_kpa, tissue) runs after each load step 1..S-1 with the history's
    pressure in kPa; at the last step the tissue is the final, equilibrated one."""
    nodes, cells = tube()
    pts = lattice_in_tube(nodes, cells, spacing=2 * R)
    tissue = ab_models.make_tissue(pts, R)
    field = ab_models.ForceField(MEDIA)
    history = affine_history(nodes, cells, [(stretch(1.0, 1.0 + 0.02 * s), np.zeros(3)) for s in range(1, 4)])
    W = interpolation_operator(nodes, cells, tissue.reference)
    seen = []

    def on_step(step, pressure_kpa, t):
        seen.append((step, pressure_kpa, t.positions.copy(), t.mobile.all()))

    drive_tissue(tissue, field, history, W, ends="fixed", near_lumen=near_lumen, progress=False, on_step=on_step)
    assert [s for s, *_ in seen] == [1, 2, 3]
    assert [p for _, p, *_ in seen] == pytest.approx(history.pressure_mpa[1:] * 1e3)
    assert all(mobile for *_, mobile in seen[:-1]) and not seen[-1][3]  # lumen fixed only at the end
    assert np.array_equal(seen[-1][2], tissue.positions)


def test_bad_drive_input():
    nodes, cells = tube()
    pts = lattice_in_tube(nodes, cells, spacing=2.6 * R)
    tissue = ab_models.make_tissue(pts, R)
    field = ab_models.ForceField(MEDIA)
    history = affine_history(nodes, cells, [(stretch(1.0, 1.1), np.zeros(3))])
    W = interpolation_operator(nodes, cells, tissue.reference)
    kw = dict(near_lumen=near_lumen, progress=False)
    with pytest.raises(CouplingError, match="ends must be one of"):
        drive_tissue(tissue, field, history, W, ends="clamped", **kw)
    with pytest.raises(CouplingError, match="operator has shape"):
        drive_tissue(tissue, field, history, W[:-1], ends="free", **kw)
    # operator built on the seeded points instead of the tissue's (space-filling-curve) order
    W_wrong = interpolation_operator(nodes, cells, pts)
    assert not np.array_equal(tissue.order, np.arange(len(pts)))
    with pytest.raises(CouplingError, match="build the operator on tissue.reference"):
        drive_tissue(tissue, field, history, W_wrong, ends="free", **kw)
    with pytest.raises(CouplingError, match="near_lumen must be a function"):
        drive_tissue(tissue, field, history, W, ends="free", near_lumen=RI, progress=False)
    with pytest.raises(CouplingError, match="must be a scipy.sparse matrix"):
        drive_tissue(tissue, field, history, W.toarray(), ends="free", **kw)


def bonded_tube_drive(**kw):
    """A bonded lattice in the test tube driven by a stretch in 3 load steps (``kw`` to drive_tissue)."""
    nodes, cells = tube()
    tissue = ab_models.make_tissue(lattice_in_tube(nodes, cells, spacing=2.05 * R), R, cutoff=1.5)
    field = ab_models.ForceField(MEDIA)
    history = affine_history(nodes, cells, [(stretch(1.0, 1.0 + 0.02 * k), np.zeros(3)) for k in (1, 2, 3)])
    W = interpolation_operator(nodes, cells, tissue.reference)
    kw = {"tol": 1e-4, "max_iterations": 3000, **kw}
    rep = drive_tissue(tissue, field, history, W, ends="fixed", near_lumen=near_lumen, progress=False, **kw)
    return tissue, rep


class Killed(Exception):
    pass


@pytest.mark.slow
@pytest.mark.parametrize("stop", ["drive-step-0002.h5", "equilibrate.h5"])
def test_drive_resumed_from_its_checkpoints_ends_as_the_uninterrupted_one(tmp_path, stop):
    whole, rep = bonded_tube_drive()

    def kill(path):
        if path.name == stop:
            raise Killed

    with pytest.raises(Killed):
        bonded_tube_drive(checkpoint_dir=tmp_path, checkpoint_every=20, on_checkpoint=kill)
    resumed, rep2 = bonded_tube_drive(checkpoint_dir=tmp_path, checkpoint_every=20)
    assert np.array_equal(resumed.positions, whole.positions)
    assert rep2.equilibration["iterations"] == rep.equilibration["iterations"] > 20
    assert rep2.equilibration["neighbour_rebuilds"] == rep.equilibration["neighbour_rebuilds"]
    assert [s["iterations"] for s in rep2.steps] == [s["iterations"] for s in rep.steps]
