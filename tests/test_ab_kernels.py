"""Kernel correctness: Numba vs NumPy reference, force = -dE/dx, Newton's third law,
thread-count determinism, per-layer coefficient rule."""
import numba
import numpy as np
import pytest

import ab_models as ab
from ab_models import reference as ref

MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])


@pytest.mark.parametrize("spread", [0.0, 0.3])
def test_forces_match_numpy_reference(spread, cluster):
    p, r = cluster(spread=spread)
    b = ab.build_bonds(p, r, 1.3)
    assert len(b) > 100
    f = ab.interaction_forces(p, r, b, MEDIA)
    f0 = ref.interaction_forces_np(p, r, b, MEDIA)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    # per-bond coefficients and explicit rest lengths
    rng = np.random.default_rng(0)
    cb = rng.uniform(0, 1, (len(b), 6)) * [0.1, 1, 1, 1, 10, 100]
    rest = 0.9 * (r[b[:, 0]] + r[b[:, 1]])
    f = ab.interaction_forces(p, r, b, cb, B=0.3, rest_length=rest)
    f0 = ref.interaction_forces_np(p, r, b, cb, b=0.3, rest_length=rest)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()


def test_virial_matches_numpy_reference(cluster):
    p, r = cluster(spread=0.2)
    b = ab.build_bonds(p, r, 1.3)
    for vol in (None, 2.5e-5):
        s = ab.virial_stress(p, r, b, MEDIA, volume=vol)
        s0 = ref.virial_stress_np(p, r, b, MEDIA, volume=vol)
        assert np.abs(s - s0).max() <= 1e-12 * np.abs(s0).max()
    assert np.allclose(ab.virial_pressure(s), -np.trace(s, axis1=1, axis2=2) / 3)


@pytest.mark.slow
def test_force_is_minus_energy_gradient(cluster):
    p, r = cluster(n=60, box=0.06, spread=0.2, seed=5)
    b = ab.build_bonds(p, r, 1.3)
    rest = 0.95 * (r[b[:, 0]] + r[b[:, 1]])  # so that bonded pairs stretch and overlap
    f = ab.interaction_forces(p, r, b, MEDIA, rest_length=rest)
    h = 1e-7
    rng = np.random.default_rng(1)
    checked = 0
    for i in rng.choice(len(p), 12, replace=False):
        for a in range(3):
            pp, pm = p.copy(), p.copy()
            pp[i, a] += h
            pm[i, a] -= h
            g = (ref.total_energy_np(pp, r, b, MEDIA, rest_length=rest)
                 - ref.total_energy_np(pm, r, b, MEDIA, rest_length=rest)) / (2 * h)
            assert abs(-g - f[i, a]) <= 1e-6 * np.abs(f).max()
            checked += abs(f[i, a]) > 1e-3 * np.abs(f).max()
    assert checked > 10


@pytest.mark.parametrize("volumetric", [False, True])
def test_newton_third_law_and_thread_determinism(volumetric, cluster):
    """Both tissue force kernels (unequal radii: the general CSR kernel), with and without
    the volumetric term: the same forces bit for bit on one thread and on all, and zero
    net force."""
    p, r = cluster(n=2000, box=0.25, spread=0.2)
    rest = "initial" if volumetric else "contact"
    t = ab.make_tissue(p, r, cutoff=1.3, rest_length=rest)
    if volumetric:
        t.positions[:] = t.reference * [1.03, 0.99, 1.0] + np.random.default_rng(1).uniform(-0.003, 0.003, p.shape)
        t.invalidate()
    field = ab.ForceField(MEDIA, rest_length=rest, bond_compression="odd" if volumetric else "none",
                          volume_modulus=0.4 if volumetric else 0.0, agent_volume=3e-5 if volumetric else None)
    nt = numba.get_num_threads()
    numba.set_num_threads(1)
    f1 = ab.tissue_forces(t, field).copy()
    numba.set_num_threads(nt)
    f2 = ab.tissue_forces(t, field)
    assert np.array_equal(f1, f2)
    assert np.abs(f1.sum(axis=0)).max() <= 1e-13 * np.abs(f1).max() * np.sqrt(len(p))


def test_tissue_forces_layer_rule_and_order(cluster):
    p, r = cluster(n=400, box=0.15)
    layer = (p[:, 0] > 0.075).astype(np.int8)
    coefs = np.array([MEDIA, [0.014, 0, 0, 0, 40, 175]])
    t = ab.make_tissue(p, r, layer=layer, cutoff=1.2)
    field = ab.ForceField(coefs)
    f = ab.tissue_forces(t, field)
    b = t.bonds()
    cb = 0.5 * (coefs[t.layer[b[:, 0]]] + coefs[t.layer[b[:, 1]]])
    f0 = ref.interaction_forces_np(t.positions, t.radius, b, cb)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    # tissue agent i is input point order[i]
    assert np.array_equal(t.positions, p[t.order])
    assert np.array_equal(np.sort(t.order), np.arange(len(p)))


def test_initial_rest_length_gives_bond_free_start(cluster):
    p, r = cluster(n=300, box=0.2)
    t = ab.make_tissue(p, r, cutoff=1.2, rest_length="initial")
    b = t.bonds()
    d = np.linalg.norm(t.positions[b[:, 0]] - t.positions[b[:, 1]], axis=1)
    assert np.allclose(t.bond_rest_pairs(), d)
    f_tissue = ab.tissue_forces(t, ab.ForceField(MEDIA, rest_length="initial"))
    f_rep = ref.interaction_forces_np(t.positions, t.radius, np.zeros((0, 2), int), MEDIA)
    assert np.abs(f_tissue - f_rep).max() <= 1e-12 * np.abs(f_rep).max()


def test_rest_length_tissue_names_initial():
    with pytest.raises(ab.ABInputError, match="'initial'"):
        ab.ForceField(MEDIA, rest_length="tissue")


def test_characteristic_force_is_isr3d_definition():
    r = 0.015
    field = ab.ForceField(MEDIA)
    fh = ref.hertz_force_np(r, r, r, 0.2)
    fb = ref.bond_force_np(np.array([2.3 * r]), 2 * r, r, r, MEDIA)[0]
    assert ab.characteristic_force(field, r) == pytest.approx(max(fh, fb), rel=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("spread", [0.0, 0.3])
def test_bond_compression_matches_reference_and_energy(spread, cluster):
    """bond_compression "odd": bonds shorter than their rest length push, with the odd
    extension of the polynomial; Numba (public API and tissue kernels, general and uniform
    fast path) equals the NumPy reference, and the force is minus the energy gradient."""
    p, r = cluster(n=120, box=0.08, spread=spread, seed=7)
    b = ab.build_bonds(p, r, 1.3)
    rest = 1.02 * (r[b[:, 0]] + r[b[:, 1]])  # most bonds start compressed
    coef = np.array([0.2, 0.5, 0, 3.0, 0, 180.0])
    f = ab.interaction_forces(p, r, b, coef, rest_length=rest, bond_compression="odd")
    f0 = ref.interaction_forces_np(p, r, b, coef, rest_length=rest, compress=True)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    assert not np.allclose(f, ref.interaction_forces_np(p, r, b, coef, rest_length=rest))
    s = ab.virial_stress(p, r, b, coef, rest_length=rest, bond_compression="odd")
    s0 = ref.virial_stress_np(p, r, b, coef, rest_length=rest, compress=True)
    assert np.abs(s - s0).max() <= 1e-12 * np.abs(s0).max()
    h = 1e-7
    for i in (0, 17, 33):
        for a in range(3):
            pp, pm = p.copy(), p.copy()
            pp[i, a] += h
            pm[i, a] -= h
            g = (ref.total_energy_np(pp, r, b, coef, rest_length=rest, compress=True)
                 - ref.total_energy_np(pm, r, b, coef, rest_length=rest, compress=True)) / (2 * h)
            assert abs(-g - f[i, a]) <= 1e-6 * np.abs(f).max()
    # tissue kernels: "contact" rest (the uniform fast path when spread = 0) and "initial"
    for rest_mode in ("contact", "initial"):
        t = ab.make_tissue(p, r, cutoff=1.3, rest_length=rest_mode)
        t.positions[:] *= 0.97  # compress the cluster so that bonds shorten
        t.invalidate()
        field = ab.ForceField(coef, rest_length=rest_mode, bond_compression="odd")
        ft = ab.tissue_forces(t, field)
        tb = t.bonds()
        trest = None if rest_mode == "contact" else t.bond_rest_pairs()
        fr = ref.interaction_forces_np(t.positions, t.radius, tb, coef, rest_length=trest, compress=True)
        assert np.abs(ft - fr).max() <= 1e-12 * np.abs(fr).max()
        sv = ab.tissue_virial_stress(t, field)
        sr = ref.virial_stress_np(t.positions, t.radius, tb, coef, rest_length=trest, compress=True)
        assert np.abs(sv - sr).max() <= 1e-12 * np.abs(sr).max()


def test_bond_compression_rejects_unknown_mode(cluster):
    with pytest.raises(ab.ABInputError, match="bond_compression"):
        ab.ForceField(MEDIA, bond_compression="both")
    p, r = cluster(n=20)
    with pytest.raises(ab.ABInputError, match="bond_compression"):
        ab.interaction_forces(p, r, np.zeros((0, 2), int), MEDIA, bond_compression="yes")


def _uniform_tissue(n=3000, box=0.3, seed=7):
    """Poisson-disc block with one radius, squeezed by 8 % so that bonds stretch nowhere but
    many pairs overlap, then randomly perturbed so that some bonds stretch too."""
    p = ab.seed_poisson_disc(None, [0, 0, 0], [box] * 3, 1.73 * 0.015, seed=seed)
    p = 0.92 * p + np.random.default_rng(seed).normal(0, 0.002, p.shape)
    return ab.make_tissue(p, 0.015, cutoff=1.5)


def test_general_kernel_on_one_radius_matches_reference_sell_and_threads():
    """Two layers with equal coefficients send a one-radius tissue to the general CSR
    kernel (kernels.forces_nl, uniform branch); one layer to the SELL kernel. Both match the
    NumPy reference; the general kernel's forces and integrator sums are bitwise the same on
    one thread and on all, and its sums agree with the SELL kernel's."""
    t = _uniform_tissue()
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA)
    m = t.n_agents
    v = np.random.default_rng(0).normal(0, 1, (m, 3))
    mob = np.ascontiguousarray(t.mobile)
    nl = ab.NeighbourList(t)
    layered = t.layer.copy()
    layered[: m // 2] = 1
    res = {}
    nt = numba.get_num_threads()
    for threads in sorted({1, nt}):
        numba.set_num_threads(threads)
        try:
            t.layer[:] = layered
            nl.rebuild(t)
            f = np.empty((m, 3))
            st = ab.evaluate_forces(t, ab.ForceField(np.array([MEDIA, MEDIA])), nl, f, v, mob)
        finally:
            numba.set_num_threads(nt)
            t.layer[:] = 0
        res[threads] = (f, st)
        assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    assert np.array_equal(res[1][0], res[nt][0]) and res[1][1] == res[nt][1]
    nl.rebuild(t)
    f_sell = np.empty((m, 3))
    st_sell = ab.evaluate_forces(t, ab.ForceField(MEDIA), nl, f_sell, v, mob)
    assert set(nl._sell) == {False} and np.abs(f_sell - f0).max() <= 1e-12 * np.abs(f0).max()
    assert np.allclose(st_sell, res[1][1], rtol=1e-12, atol=0)
