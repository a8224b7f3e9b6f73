"""Integrators, mobility masks, checkpoint/resume, trajectory driving, virial checks, I/O."""
import numpy as np
import pytest

import ab_models as ab
from ab_models import reference as ref

MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])
R = 0.015


def random_block(n=400, box=0.14, seed=2):
    p = np.random.default_rng(seed).uniform(0, box, (n, 3))
    return ab.make_tissue(p, R, cutoff=1.2)


@pytest.mark.parametrize("method", ["fire", "overdamped"])
def test_equilibrate_converges_and_respects_masks(method):
    t = random_block(200, 0.11)
    t.mobile[:20] = False
    t.mobile[20:40, 0] = False
    start = t.positions.copy()
    field = ab.ForceField(MEDIA)
    rep = ab.equilibrate(t, field, tol=1e-3, max_iterations=20000, method=method)
    assert rep.converged and rep["converged"]
    f = ab.tissue_forces(t, field)
    assert np.abs(f[t.mobile]).max() < 1e-3 * ab.characteristic_force(field, R)
    assert np.array_equal(t.positions[:20], start[:20])
    assert np.array_equal(t.positions[20:40, 0], start[20:40, 0])
    assert np.abs(t.positions[40:] - start[40:]).max() > 0.1 * R


def test_checkpoint_resume(tmp_path):
    field = ab.ForceField(MEDIA)
    ck = tmp_path / "eq.h5"
    t = random_block()
    r1 = ab.equilibrate(t, field, max_iterations=60, checkpoint=ab.checkpoint_writer(ck, t, field),
                        checkpoint_every=25)
    assert not r1.converged and r1.iterations == 60 and ck.exists()
    t2 = random_block()  # fresh tissue, same reference state: resumes from the file
    state = ab.load_checkpoint(ck, t2, field)
    assert state.iteration == 60 and np.array_equal(t2.positions, t.positions)
    r2 = ab.equilibrate(t2, field, max_iterations=20000, state=state)
    assert r2.resumed_from == 60 and r2.converged and r2.iterations > 60
    t3 = random_block()
    r3 = ab.equilibrate(t3, field, max_iterations=20000)
    assert r3.converged
    other = random_block(seed=9)
    with pytest.raises(ab.ABInputError, match="checkpoint"):
        ab.load_checkpoint(ck, other, field)
    with pytest.raises(ab.ABInputError, match="checkpoint_writer"):
        ab.equilibrate(other, field, checkpoint=ck)


def test_checkpoint_callable_is_called_every_n_iterations_and_at_the_end():
    t = random_block()
    seen = []
    ab.equilibrate(t, ab.ForceField(MEDIA), max_iterations=60, checkpoint_every=25,
                   checkpoint=lambda tissue, state, it: seen.append((tissue is t, it, state.iteration)))
    assert seen == [(True, 25, 25), (True, 50, 50), (True, 60, 60)]


def test_fire_steps_by_hand_equal_equilibrate():
    """equilibrate is a loop around fire_init / evaluate_forces / fire_step: the same steps
    written out by hand give bit-identical positions."""
    field = ab.ForceField(MEDIA)
    t, t2 = random_block(), random_block()
    rep = ab.equilibrate(t, field, tol=1e-12, max_iterations=40)
    state = ab.fire_init(t2, field)
    nl = ab.NeighbourList(t2)
    f = np.empty_like(t2.positions)
    dmax = 0.05 * R
    for _ in range(40):
        stats = ab.evaluate_forces(t2, field, nl, f, state.velocity, t2.mobile)
        if not stats.max_disp_sq <= nl.limit2():
            nl.rebuild(t2)
            stats = ab.evaluate_forces(t2, field, nl, f, state.velocity, t2.mobile)
        ab.fire_step(state, t2.positions, f, stats, t2.mobile, dmax)
    assert rep.iterations == 40 and np.array_equal(t.positions, t2.positions)


def test_follow_trajectory_translation_and_fixed_agents():
    field = ab.ForceField(MEDIA)
    t = random_block()
    ab.equilibrate(t, field)
    x0 = t.positions.copy()
    inc = np.tile([0.01, -0.02, 0.005], (t.n_agents, 1))
    rep = ab.follow_trajectory(t, field, inc, substeps=4, relax_iterations=20, tol=1e-3)
    # a rigid translation changes no pair distance: the tissue stays in equilibrium
    assert np.abs(t.positions - (x0 + inc)).max() < 1e-9
    assert rep.max_force_ratio < 1e-3
    # immobile agents follow the prescribed displacement exactly; mobile ones relax
    t.mobile[:] = False
    t.mobile[::3] = True
    x1 = t.positions.copy()
    stretch = (np.diag([0.1, 0.0, 0.0]) @ (x1 - x1.mean(0)).T).T
    ab.follow_trajectory(t, field, stretch, substeps=2, relax_iterations=30)
    fixed = ~t.mobile[:, 0]
    assert np.allclose(t.positions[fixed], x1[fixed] + stretch[fixed], atol=1e-14)
    assert np.abs(t.positions[~fixed] - (x1 + stretch)[~fixed]).max() > 0


def test_follow_trajectory_skin_check_relative_to_prescribed_motion():
    """The neighbour list is carried along with the prescribed increment: a large rigid
    translation or a smooth stretch triggers no rebuild, yet the forces equal those from a
    freshly built list; a strain larger than the skin allows forces a rebuild."""
    field = ab.ForceField(MEDIA)
    t = random_block()
    nl = ab.NeighbourList(t)
    ab.equilibrate(t, field, nlist=nl)
    builds = nl.builds
    inc = np.tile([0.3, -0.2, 0.1], (t.n_agents, 1))  # 20 radii: the absolute check would rebuild each substep
    ab.follow_trajectory(t, field, inc, substeps=4, relax_iterations=5, nlist=nl)
    assert nl.builds == builds
    x = t.positions - t.positions.mean(0)
    ab.follow_trajectory(t, field, 0.02 * x * [1.0, -0.5, -0.5], substeps=4, relax_iterations=10, nlist=nl)
    assert nl.builds == builds
    f = ab.tissue_forces(t, field, nlist=nl)
    assert nl.builds == builds
    assert np.allclose(f, ab.tissue_forces(t, field), rtol=0, atol=1e-12 * np.abs(f).max())  # a new list
    x = t.positions - t.positions.mean(0)
    ab.follow_trajectory(t, field, 0.5 * x * [1.0, -0.5, -0.5], substeps=2, relax_iterations=3, nlist=nl)
    assert nl.builds > builds
    # and after that the list is again complete
    f = ab.tissue_forces(t, field, nlist=nl)
    assert np.allclose(f, ab.tissue_forces(t, field), rtol=0, atol=1e-12 * np.abs(f).max())


def test_neighbour_list_follows_invalidate_and_rejects_other_objects():
    field = ab.ForceField(MEDIA)
    t = random_block()
    nl = ab.NeighbourList(t, skin=0.5 * R)
    assert nl.skin == 0.5 * R and nl.builds == 1 and not nl.update(t)
    t.invalidate()
    assert nl.update(t) and nl.builds == 2
    other = random_block(seed=4)
    ab.tissue_forces(other, field, nlist=nl)  # another tissue: rebuilt for it
    assert nl.builds == 3 and nl.matches(other) and not nl.matches(t)
    rep = ab.equilibrate(t, field, max_iterations=3, nlist=nl)
    assert rep.neighbour_rebuilds == 1 and nl.builds == 4
    with pytest.raises(ab.ABInputError, match="NeighbourList"):
        ab.tissue_forces(t, field, nlist="list")
    with pytest.raises(ab.ABInputError, match="skin"):
        ab.NeighbourList(t, skin=0.0)


def lattice(n, a):
    g = np.arange(n) * a
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_virial_affine_stretch_matches_analytic_bond_sum():
    n, a = 7, 2 * R
    p = lattice(n, a)
    coefs = np.array([0.05, 0.3, 0, 1.0, 0, 180.0])
    t = ab.make_tissue(p, R, cutoff=1.2)  # simple cubic: 6 nearest-neighbour bonds of length 2R
    lam = 1.2
    t.positions[:, 0] *= lam
    field = ab.ForceField(coefs)
    s_sphere = ab.tissue_virial_stress(t, field, volume=lam * a ** 3)
    interior = np.all((t.reference > 0.5 * a) & (t.reference < (n - 1.5) * a), axis=1)
    # analytic per-agent value: sigma_xx = sum_k c_k (lam - 1)^k, the other components 0
    expect = sum(c * (lam - 1) ** (k + 1) for k, c in enumerate(coefs))
    assert np.allclose(s_sphere[interior, 0, 0], expect, rtol=1e-12)
    assert np.abs(s_sphere[interior][:, [1, 2], :]).max() < 1e-12 * expect
    # whole block: sum_i V_i sigma_i = sum over bonds of F d n n (analytic, per bond)
    b = t.bonds()
    vec = t.positions[b[:, 1]] - t.positions[b[:, 0]]
    d = np.linalg.norm(vec, axis=1)
    fb = ref.bond_force_np(d, 2 * R, R, R, coefs)
    w = np.einsum("k,ka,kb->ab", fb / d, vec, vec)
    vol = lam * (n * a) ** 3
    s_tissue = ab.tissue_virial_stress(t, field, volume=vol / t.n_agents)
    assert np.allclose(s_tissue.mean(axis=0), w / vol, rtol=1e-12, atol=1e-15)


def test_unloaded_equilibrated_block_has_zero_mean_stress():
    field = ab.ForceField(MEDIA)
    t = random_block(600, 0.16)
    s_before = ab.tissue_virial_stress(t, field).mean(axis=0)
    rep = ab.equilibrate(t, field, tol=1e-4)
    assert rep.converged
    s = ab.tissue_virial_stress(t, field)
    # virial theorem: sum_i V_i sigma_i = -sum_i (x_i - c) F_i, bounded by the residual
    c = t.positions.mean(axis=0)
    fres = ab.tissue_forces(t, field)
    bound = np.sum(np.linalg.norm(t.positions - c, axis=1) * np.linalg.norm(fres, axis=1))
    vsum = 4 / 3 * np.pi * R ** 3 * t.n_agents
    assert np.abs(s.mean(axis=0)).max() * vsum <= bound * (1 + 1e-9)
    assert np.abs(s.mean(axis=0)).max() < 1e-3 * np.abs(s_before).max()


def test_save_load_and_vtp(tmp_path):
    t = random_block(100)
    t.mobile[::7, 2] = False
    ab.save_tissue(tmp_path / "t.h5", t)
    u = ab.load_tissue(tmp_path / "t.h5")
    for name in ("positions", "reference", "radius", "layer", "mobile", "bond_ptr", "bond_nbr", "bond_rest", "order"):
        assert np.array_equal(getattr(t, name), getattr(u, name)), name
    assert u.n_bonds == t.n_bonds and np.array_equal(u.bonds(), t.bonds())
    import pyvista as pv
    s = ab.tissue_virial_stress(t, ab.ForceField(MEDIA))
    ab.write_vtp(tmp_path / "a.vtp", t, {"pressure": ab.virial_pressure(s), "force": ab.tissue_forces(t, ab.ForceField(MEDIA))})
    m = pv.read(tmp_path / "a.vtp")
    assert m.n_points == t.n_agents and np.allclose(m.point_data["pressure"], ab.virial_pressure(s))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.vtp", "t.h5"]
    with pytest.raises(ab.ABInputError):
        ab.load_tissue(tmp_path / "a.vtp")
