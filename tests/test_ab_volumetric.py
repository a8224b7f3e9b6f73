"""The volumetric many-body term (ab_models.volumetric): Numba kernels against the NumPy
reference, force = -dU/dx, no torque, the exact
bulk stress of a homogeneous dilatation, nothing at all for a finite isochoric deformation,
images, and input checks."""
import numpy as np
import pytest

import ab_models as ab
from ab_models import reference as ref
from ab_models import volumetric as vm
from ab_models.forces import volumetric_terms
from ab_models.symmetry import make_mirrored_tissue

COEF = np.array([0.2, 0.5, 0, 3.0, 0, 180.0])
K = 0.4        # MPa
V = 3.0e-5     # mm^3 per agent


def poisson_block(box=0.3, r=0.015, seed=3):
    p = ab.seed_poisson_disc(None, [0, 0, 0], [box, box, box], ab.default_min_distance(r), seed=seed)
    return p, np.full(len(p), r)


def deformed(p, seed=1, amp=0.003):
    """A non-affine deformation of p: stretch, shear and random jitter (mm)."""
    rng = np.random.default_rng(seed)
    F = np.array([[1.05, 0.03, 0.0], [0.0, 0.98, 0.02], [0.01, 0.0, 1.01]])
    return p @ F.T + amp * rng.uniform(-1, 1, p.shape)


@pytest.mark.parametrize("spread", [0.0, 0.3])
def test_public_api_matches_reference(spread, cluster):
    p0, r = cluster(n=150, seed=7, box=0.09, spread=spread)
    b = ab.build_bonds(p0, r, 1.3)
    p = deformed(p0)
    rest = 1.01 * (r[b[:, 0]] + r[b[:, 1]])
    kw = dict(rest_length=rest, volume_modulus=K, agent_volume=V, reference_positions=p0)
    f = ab.interaction_forces(p, r, b, COEF, bond_compression="odd", **kw)
    f0 = ref.interaction_forces_np(p, r, b, COEF, compress=True, **kw)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    # the term is really there, and of the size of the bond forces
    fb = ref.interaction_forces_np(p, r, b, COEF, rest_length=rest, compress=True)
    assert 1e-3 < np.abs(f0 - fb).max() / np.abs(fb).max() < 1e3
    s = ab.virial_stress(p, r, b, COEF, bond_compression="odd", volume=V, **kw)
    s0 = ref.virial_stress_np(p, r, b, COEF, compress=True, volume=V, **kw)
    assert np.abs(s - s0).max() <= 1e-12 * np.abs(s0).max()


@pytest.mark.parametrize("spread,rest_mode", [(0.0, "initial"), (0.0, "contact"), (0.3, "initial"),
                                              (0.3, "contact")])
def test_tissue_kernels_match_reference(spread, rest_mode, cluster):
    """General kernel (spread radii) and uniform fast path, both rest-length modes."""
    p, r = cluster(n=200, seed=7, box=0.1, spread=spread)
    t = ab.make_tissue(p, r, cutoff=1.3, rest_length=rest_mode)
    t.positions[:] = deformed(t.reference)
    t.invalidate()
    field = ab.ForceField(COEF, rest_length=rest_mode, bond_compression="odd", volume_modulus=K, agent_volume=V)
    tb = t.bonds()
    trest = t.radius[tb[:, 0]] + t.radius[tb[:, 1]] if rest_mode == "contact" else t.bond_rest_pairs()
    kw = dict(rest_length=trest, compress=True, volume_modulus=K, agent_volume=V, reference_positions=t.reference)
    ft = ab.tissue_forces(t, field)
    fr = ref.interaction_forces_np(t.positions, t.radius, tb, COEF, **kw)
    assert np.abs(ft - fr).max() <= 1e-12 * np.abs(fr).max()
    sv = ab.tissue_virial_stress(t, field, volume=V)
    sr = ref.virial_stress_np(t.positions, t.radius, tb, COEF, volume=V, **kw)
    assert np.abs(sv - sr).max() <= 1e-12 * np.abs(sr).max()


@pytest.mark.slow
def test_force_is_minus_energy_gradient(cluster):
    p0, r = cluster(n=60, box=0.06, spread=0.2, seed=5)
    b = ab.build_bonds(p0, r, 1.3)
    p = deformed(p0, amp=0.002)
    rest = 0.97 * (r[b[:, 0]] + r[b[:, 1]])
    kw = dict(rest_length=rest, volume_modulus=K, agent_volume=V, reference_positions=p0)
    f = ab.interaction_forces(p, r, b, COEF, bond_compression="odd", **kw)
    fv = f - ab.interaction_forces(p, r, b, COEF, bond_compression="odd", rest_length=rest)
    assert np.abs(fv).max() > 1e-3 * np.abs(f).max()
    h = 1e-7
    for i in (0, 11, 29, 47):
        for a in range(3):
            pp, pm = p.copy(), p.copy()
            pp[i, a] += h
            pm[i, a] -= h
            g = (ref.total_energy_np(pp, r, b, COEF, compress=True, **kw)
                 - ref.total_energy_np(pm, r, b, COEF, compress=True, **kw)) / (2 * h)
            assert abs(-g - f[i, a]) <= 1e-6 * np.abs(f).max()
            gv = (vm.volumetric_energy_np(pp, p0, b, K, V) - vm.volumetric_energy_np(pm, p0, b, K, V)) / (2 * h)
            assert abs(-gv - fv[i, a]) <= 1e-6 * np.abs(fv).max()


def test_volumetric_forces_exert_no_torque(cluster):
    """U is rotation invariant: the volumetric forces carry no net torque (thread
    determinism and zero net force: test_ab_kernels)."""
    p, r = cluster(n=2000, seed=7, box=0.25, spread=0.2)
    t = ab.make_tissue(p, r, cutoff=1.3, rest_length="initial")
    t.positions[:] = deformed(t.reference)
    t.invalidate()
    field = ab.ForceField(COEF, rest_length="initial", bond_compression="odd", volume_modulus=K, agent_volume=V)
    f1 = ab.tissue_forces(t, field)
    f0 = ab.tissue_forces(t, ab.ForceField(COEF, rest_length="initial", bond_compression="odd"))
    torque = np.cross(t.positions, f1 - f0).sum(axis=0)
    assert np.abs(torque).max() <= 1e-11 * np.abs(f1 - f0).max() * np.sqrt(len(p)) * 0.25


def test_affine_dilatation_gives_the_exact_bulk_stress():
    """Homogeneous stretch lambda of a block with no other interaction: every local F is
    exactly lambda I, so each agent's volumetric stress is K (J - 1) J on the diagonal
    (J = lambda^3, virial volume V)."""
    p, r = poisson_block()
    t = ab.make_tissue(p, r, cutoff=1.5, rest_length="initial")
    field = ab.ForceField(np.zeros(6), rest_length="initial", volume_modulus=K, agent_volume=V)
    hertz = ab.ForceField(np.zeros(6), rest_length="initial")
    q = t.n_agents
    for lam in (1.002, 1.1, 0.9):
        t.positions[:] = t.reference * lam
        t.invalidate()
        s = ab.tissue_virial_stress(t, field, volume=V) - ab.tissue_virial_stress(t, hertz, volume=V)
        has = vm._local_f_np(t.positions, t.reference, t.bonds())[2]  # >= 3 bonds spanning 3D
        assert has.sum() > 0.95 * q
        expect = K * (lam ** 3 - 1) * lam ** 3
        assert np.allclose(s[has], expect * np.eye(3), rtol=1e-10, atol=1e-12 * abs(expect))
        assert np.all(s[~has] == 0)


def test_isochoric_deformation_costs_nothing():
    """A finite isochoric affine deformation (pure shear 1.2 and a rotation) leaves every
    J_i = 1: no volumetric force and no volumetric stress, exactly (round-off)."""
    p, r = poisson_block()
    t = ab.make_tissue(p, r, cutoff=1.5, rest_length="initial")
    field = ab.ForceField(np.zeros(6), rest_length="initial", volume_modulus=K, agent_volume=V)
    c, sn = np.cos(0.4), np.sin(0.4)
    F = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]) @ np.diag([1.2, 1 / 1.2, 1.0])
    t.positions[:] = t.reference @ F.T
    t.invalidate()
    hertz = ab.ForceField(np.zeros(6), rest_length="initial")
    f = ab.tissue_forces(t, field) - ab.tissue_forces(t, hertz)
    s = ab.tissue_virial_stress(t, field, volume=V) - ab.tissue_virial_stress(t, hertz, volume=V)
    # scale: the force of the same block dilated by 1 %
    t.positions[:] = t.reference * 1.01
    t.invalidate()
    fscale = np.abs(ab.tissue_forces(t, field) - ab.tissue_forces(t, hertz)).max()
    assert np.abs(f).max() < 1e-9 * fscale
    assert np.abs(s).max() < 1e-9 * K * 0.01


def test_images_take_their_sources_coefficients():
    p, r = poisson_block(box=0.2)
    p = p[p[:, 1] > 0.02]  # clear of the plane y = 0 (no agents on it)
    m = make_mirrored_tissue(p, 0.015, [(1, 0.0)], 0.06, cutoff=1.5, rest_length="initial")
    m.positions[:m.images.n_real] *= 1.02
    m.images.apply(m.positions)
    m.invalidate()
    field = ab.ForceField(COEF, rest_length="initial", bond_compression="odd", volume_modulus=K, agent_volume=V)
    q = volumetric_terms(m, field, ab.NeighbourList(m))
    im = m.images
    sg = im.sign
    mirrored = (q[im.src, :9].reshape(-1, 3, 3) * sg[:, :, None] * sg[:, None, :]).reshape(-1, 9)
    assert np.array_equal(q[im.n_real:, :9], mirrored)
    assert np.array_equal(q[im.n_real:, 9], q[im.src, 9])
    assert np.any(q[:im.n_real] != 0)


def test_input_checks(cluster):
    with pytest.raises(ab.ABInputError, match="volume_modulus"):
        ab.ForceField(COEF, volume_modulus=-1.0, agent_volume=V)
    with pytest.raises(ab.ABInputError, match="agent_volume"):
        ab.ForceField(COEF, volume_modulus=K)
    with pytest.raises(ab.ABInputError, match="volume_modulus"):
        ab.ForceField(COEF, volume_modulus=float("nan"), agent_volume=V)
    p, r = cluster(n=20, seed=7, box=0.09)
    with pytest.raises(ab.ABInputError, match="agent_volume"):
        ab.interaction_forces(p, r, np.zeros((0, 2), int), COEF, volume_modulus=K, agent_volume=0.0)
    with pytest.raises(ab.ABInputError, match="reference_positions"):
        ab.interaction_forces(p, r, np.zeros((0, 2), int), COEF, volume_modulus=K, agent_volume=V)
    # off by default: the paper's pair model
    assert not ab.ForceField(COEF).volumetric
