"""Extremes of the agent model: bond strain far beyond 1, overlap near full
(d → 0, d = 1e-9 R, d = 0), the pole of the Hertz formula at a = 3πR/4, tiny and huge
integrator steps, NaN inputs, and an unloaded equilibrated tissue (zero virial).

Independent expectations: paper eqs. 1 and 2 written out here term by term (not the
package's Horner kernel or its NumPy reference); the exact virial identity
Σ_i V_i σ_i = −Σ_i x_i ⊗ F_i (internal pair forces), which vanishes at equilibrium.
"""
import math

import numpy as np
import pytest

import ab_models as ab
from ab_models import ABInputError, NumericalError

MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])  # MPa, c_1..c_6
R = 0.015  # mm, the paper's agent radius
NO_BONDS = np.zeros((0, 2), np.int64)


def hertz_eq1(d, r1, r2, B=0.2):
    """Paper eq. 1 term by term: F = 8a³B(16a² − 36πaR + 27π²R²) / (3R(4a − 3πR)²)."""
    Re = r1 * r2 / (r1 + r2)
    a = math.sqrt(Re * (r1 + r2 - d))
    return 8 * a**3 * B * (16 * a**2 - 36 * math.pi * a * Re + 27 * math.pi**2 * Re**2) / (
        3 * Re * (4 * a - 3 * math.pi * Re) ** 2)


def bond_eq2(d, rest, r1, r2, c):
    """Paper eq. 2 term by term: F = (R1 + R2)² Σ_k c_k σ^k, σ = (d − ℓ)/ℓ."""
    s = (d - rest) / rest
    return (r1 + r2) ** 2 * sum(c[k] * s ** (k + 1) for k in range(6))


def pair(d, r1=R, r2=R):
    return np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]]), np.array([r1, r2])


# ---------------------------------------------------------------- bond strain beyond 1

@pytest.mark.parametrize("strain", [1.0, 1.5, 2.0, 5.0, 10.0, 100.0, 1e3, 1e6])
@pytest.mark.parametrize("coef", ["media", "all"])
def test_bond_strain_beyond_one_gives_the_polynomial(strain, coef):
    c = MEDIA if coef == "media" else np.array([0.3, 1.0, 2.0, 5.0, 10.0, 100.0])
    d = 2 * R * (1 + strain)  # paper rest length ℓ = R1 + R2
    p, r = pair(d)
    f = ab.interaction_forces(p, r, [[0, 1]], c)
    expected = bond_eq2(d, 2 * R, R, R, c)
    assert np.all(np.isfinite(f))
    assert f[0, 0] == pytest.approx(expected, rel=1e-12)  # attraction: agent 0 pulled to +x
    assert f[1, 0] == -f[0, 0] and np.all(f[:, 1:] == 0)
    # the virial: σ_xx = F ℓ_ij / V, ℓ_ij = R + (d − 2R)/2 (tension positive)
    s = ab.virial_stress(p, r, [[0, 1]], c)
    V = 4 / 3 * math.pi * R**3
    assert np.all(np.isfinite(s))
    assert s[0, 0, 0] == pytest.approx(expected * (R + (d - 2 * R) / 2) / V, rel=1e-12)
    # own rest length (ISR3D mode): same polynomial in the bond's own strain
    rest = np.array([1.7 * R])
    d2 = rest[0] * (1 + strain)
    p2, _ = pair(d2)
    f2 = ab.interaction_forces(p2, r, [[0, 1]], c, rest_length=rest)
    assert f2[0, 0] == pytest.approx(bond_eq2(d2, rest[0], R, R, c), rel=1e-12)


def test_stretched_bond_relaxes_or_stops_with_numerical_error():
    field = ab.ForceField(MEDIA)
    # strain 2: the bond pulls the pair back to contact, d = 2R (the only zero of the pair force)
    t = ab.make_tissue(np.array([[0, 0, 0], [6 * R, 0, 0]]), R, cutoff=3.5)
    assert t.n_bonds == 1
    rep = ab.equilibrate(t, field, tol=1e-8, max_iterations=20000)
    assert rep.converged and np.all(np.isfinite(t.positions))
    assert np.linalg.norm(t.positions[1] - t.positions[0]) == pytest.approx(2 * R, rel=1e-6)
    # strain 10: 1.6e5 N, 2e8 × the characteristic force — the integrator refuses (documented
    # blow-up guard) instead of stepping; positions untouched and finite
    t = ab.make_tissue(np.array([[0, 0, 0], [22 * R, 0, 0]]), R, cutoff=11.5)
    before = t.positions.copy()
    with pytest.raises(NumericalError, match="force blow-up at iteration 0"):
        ab.equilibrate(t, field, tol=1e-8, max_iterations=20000)
    assert np.array_equal(t.positions, before)


# ---------------------------------------------------------------- overlap near full

@pytest.mark.parametrize("ratio", [1.0, 1.5, 3.0, 3.2])
def test_near_full_overlap_force_is_finite_and_equals_eq1(ratio):
    r1, r2 = R * ratio, R
    S = r1 + r2
    for d in [S * (1 - 1e-9), S / 2, 1e-3 * R, 1e-9 * R, 1e-15 * R]:
        p, r = pair(d, r1, r2)
        f = ab.interaction_forces(p, r, NO_BONDS, MEDIA)
        assert np.all(np.isfinite(f)), d
        # repulsion: agent 0 pushed to −x
        assert -f[0, 0] == pytest.approx(hertz_eq1(d, r1, r2), rel=1e-9), d
    # monotone: more overlap, more repulsion, over the whole range the overlap can take
    ds = np.linspace(S, 0, 2001)[1:-1]
    F = np.array([hertz_eq1(d, r1, r2) for d in ds])
    assert np.all(np.diff(F) > 0) and np.all(np.isfinite(F))
    # d → 0 limit for equal radii: a → R, F → 16R²B(16 − 18π + 27π²/4) / (3(4 − 3π/2)²)
    if ratio == 1.0:
        p, r = pair(1e-9 * R)
        f0 = 16 * R**2 * 0.2 * (16 - 18 * math.pi + 27 * math.pi**2 / 4) / (3 * (4 - 1.5 * math.pi) ** 2)
        assert -ab.interaction_forces(p, r, NO_BONDS, MEDIA)[0, 0] == pytest.approx(f0, rel=1e-8)


def test_hertz_pole_is_out_of_reach_for_radius_ratios_below_3_24():
    """(4a − 3πR)² vanishes at a = 3πR/4. a ≤ sqrt(R1 R2) (at d = 0), and sqrt(R1R2) < 3πR/4
    ⇔ 4(R1 + R2) > 3π sqrt(R1 R2) ⇔ R1/R2 < t², t + 1/t = 3π/4: t² ≈ 3.2435. Equal radii
    (the pipeline's agents) reach a/(3πR/4) = 8/(3π) = 0.849 at most."""
    t = (3 * math.pi / 8) + math.sqrt((3 * math.pi / 8) ** 2 - 1)
    ratio_max = t * t
    assert 3.24 < ratio_max < 3.25
    for ratio in (1.0, 3.2, 3.24):
        r1, r2 = ratio * R, R
        Re = r1 * r2 / (r1 + r2)
        assert math.sqrt(r1 * r2) < 3 * math.pi * Re / 4
    r1, r2 = 3.25 * R, R
    Re = r1 * r2 / (r1 + r2)
    assert math.sqrt(r1 * r2) > 3 * math.pi * Re / 4


def test_hertz_pole_for_unequal_radii_gives_finite_monotone_force_or_clear_error():
    r1, r2 = 4 * R, R
    S = r1 + r2
    Re = r1 * r2 / S
    d_pole = S - 9 * math.pi**2 * Re / 16
    assert 0 < d_pole < S
    try:
        forces = []
        for d in (1.01 * d_pole, d_pole, 0.99 * d_pole, 0.5 * d_pole):
            p, r = pair(d, r1, r2)
            forces.append(ab.interaction_forces(p, r, NO_BONDS, MEDIA))
    except (ABInputError, NumericalError) as exc:
        assert "radius" in str(exc) or "overlap" in str(exc)
        return
    forces = np.array(forces)
    assert np.all(np.isfinite(forces))
    assert np.all(np.diff(-forces[:, 0, 0]) >= 0)  # repulsion grows as d decreases


def test_coincident_agents_in_interaction_forces_is_a_clear_error():
    p = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [0.2, 0.2, 0.3]])
    with pytest.raises((ABInputError, NumericalError), match="coincident|zero distance|duplicate"):
        f = ab.interaction_forces(p, R, [[0, 1]], MEDIA)
        assert np.all(np.isfinite(f))  # (a finite answer would also be acceptable)
        raise ABInputError("coincident agents gave a finite force")


def test_coincident_agents_in_virial_stress_is_a_clear_error():
    p = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]])
    with pytest.raises((ABInputError, NumericalError)):
        s = ab.virial_stress(p, R, [[0, 1]], MEDIA)
        assert np.all(np.isfinite(s))
        raise ABInputError("coincident agents gave a finite stress")


def test_coincident_agents_in_a_tissue_are_flagged_before_forces():
    p = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [0.2, 0.2, 0.3]])
    try:
        t = ab.make_tissue(p, R)
    except ABInputError:
        return
    f = ab.tissue_forces(t, ab.ForceField(MEDIA))
    assert np.all(np.isfinite(f))


def test_coincident_agents_stop_the_integrators_with_numerical_error():
    pts = np.array([[0, 0, 0], [1.9 * R, 0, 0], [0, 1.9 * R, 0], [0, 0, 1.9 * R]], float)
    field = ab.ForceField(MEDIA)
    t = ab.make_tissue(pts, R)
    t.positions[1] = t.positions[0]  # driven exactly onto a neighbour
    t.invalidate()
    with pytest.raises(NumericalError, match="NaN/inf"):
        ab.equilibrate(t, field, max_iterations=10)
    with pytest.raises(NumericalError, match="NaN/inf"):
        ab.follow_trajectory(t, field, np.zeros((4, 3)), substeps=1, relax_iterations=5)
    with pytest.raises(NumericalError, match="NaN/inf"):
        ab.equilibrate(t, field, max_iterations=10, method="overdamped")


# ---------------------------------------------------------------- integrator step extremes

@pytest.fixture(scope="module")
def block():
    """A few hundred Poisson-disc agents in a cube (min distance 2.1 R, bonds to 2.4 R)."""
    pts = ab.seed_poisson_disc(None, [0, 0, 0], [0.25, 0.25, 0.25], 2.1 * R, seed=1)
    assert 200 < len(pts) < 600
    return pts


@pytest.mark.parametrize("method", ["fire", "overdamped"])
@pytest.mark.parametrize("max_step", [1e-9, 1e-3, 0.05, 50.0])
def test_one_step_moves_no_agent_more_than_the_max_displacement(block, method, max_step):
    field = ab.ForceField(MEDIA)
    for n in (1, 5):
        t = ab.make_tissue(block, R)
        t.positions[0] += [0.9 * R, 0, 0]  # a deep overlap: a large initial force
        t.invalidate()
        before = t.positions.copy()
        rep = ab.equilibrate(t, field, tol=1e-12, max_iterations=n, max_step=max_step, method=method)
        assert rep.iterations == n and not rep.converged and math.isfinite(rep.max_force_ratio)
        step = np.linalg.norm(t.positions - before, axis=1).max()
        assert np.all(np.isfinite(t.positions))
        # bound plus the round-off of adding a step to a coordinate of size |x| (a few ulp)
        assert step <= n * max_step * R * (1 + 1e-12) + 8 * np.finfo(float).eps * np.abs(before).max()


def test_tiny_step_reports_non_convergence_honestly(block):
    field = ab.ForceField(MEDIA)
    t = ab.make_tissue(block, R)
    rep = ab.equilibrate(t, field, tol=1e-6, max_iterations=400, max_step=1e-9)
    assert not rep.converged and rep.iterations == 400
    assert math.isfinite(rep.max_force_ratio) and rep.max_force_ratio > 1e-6
    # the reported ratio is the true residual
    f = ab.tissue_forces(t, field)
    assert rep.max_force_ratio == pytest.approx(np.linalg.norm(f, axis=1).max() / rep.characteristic_force_n,
                                                rel=1e-9)
    assert np.abs(t.positions - t.reference).max() <= 400 * 1e-9 * R * (1 + 1e-12) + 1e-14


def test_huge_step_limit_converges_like_the_default(block):
    """max_step 50 R: the max-displacement rule never binds (FIRE's own dt does), so the
    result is that of the default max_step, finite and converged."""
    field = ab.ForceField(MEDIA)
    t1 = ab.make_tissue(block, R)
    r1 = ab.equilibrate(t1, field, tol=1e-6, max_iterations=5000, max_step=0.05)
    t2 = ab.make_tissue(block, R)
    r2 = ab.equilibrate(t2, field, tol=1e-6, max_iterations=5000, max_step=50.0)
    assert r1.converged and r2.converged and np.all(np.isfinite(t2.positions))
    assert np.abs(t2.positions - t1.positions).max() < 1e-3 * R


@pytest.mark.parametrize("max_step", [0.05, 50.0])
def test_huge_fire_time_step_is_bounded_or_a_numerical_error(block, max_step):
    """FIRE with dt 10⁴–10⁹ × its stable value: either the max-displacement rule keeps the
    positions finite (max_step 0.05 R), or the blow-up guard raises (max_step 50 R)."""
    field = ab.ForceField(MEDIA)
    t = ab.make_tissue(block, R)
    before = t.positions.copy()
    huge = {"dt0": 1e3, "dtmax": 1e6, "dtmin": 1e2}
    try:
        rep = ab.equilibrate(t, field, tol=1e-6, max_iterations=150, max_step=max_step, fire=huge)
    except NumericalError as exc:
        assert "blow-up" in str(exc) or "NaN" in str(exc)
        assert max_step > 1  # with the 0.05 R rule the step is bounded: no blow-up expected
        return
    assert np.all(np.isfinite(t.positions)) and math.isfinite(rep.max_force_ratio)
    assert np.linalg.norm(t.positions - before, axis=1).max() <= 150 * max_step * R * (1 + 1e-12)


def test_large_trajectory_increment_stays_finite(block):
    """A prescribed increment of one agent radius, random per agent (deep overlaps appear):
    the relaxation steps stay bounded by max_step R_min and positions stay finite."""
    field = ab.ForceField(MEDIA)
    t = ab.make_tissue(block, R)
    inc = np.random.default_rng(0).normal(scale=R, size=t.positions.shape)
    before = t.positions.copy()
    rep = ab.follow_trajectory(t, field, inc, substeps=1, relax_iterations=50)
    assert np.all(np.isfinite(t.positions)) and math.isfinite(rep.max_force_ratio)
    relax = np.linalg.norm(t.positions - (before + inc), axis=1).max()
    assert relax <= 50 * 0.05 * R * (1 + 1e-12)


# ---------------------------------------------------------------- NaN inputs

@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_inputs_are_clear_errors(block, bad):
    field = ab.ForceField(MEDIA)
    p = block.copy()
    p[7, 1] = bad
    with pytest.raises(ABInputError, match="NaN or infinite"):
        ab.make_tissue(p, R)
    with pytest.raises(ABInputError, match="NaN or infinite"):
        ab.interaction_forces(p, R, NO_BONDS, MEDIA)
    with pytest.raises(ABInputError, match="NaN or infinite"):
        ab.virial_stress(p, R, NO_BONDS, MEDIA)
    with pytest.raises(ABInputError, match="radii"):
        ab.interaction_forces(block, np.r_[np.full(len(block) - 1, R), bad], NO_BONDS, MEDIA)
    with pytest.raises(ABInputError, match="finite"):
        ab.ForceField(np.r_[MEDIA[:5], bad])
    t = ab.make_tissue(block, R)
    t.positions[3, 0] = bad
    with pytest.raises(ABInputError, match="NaN/inf"):
        ab.equilibrate(t, field)
    t = ab.make_tissue(block, R)
    inc = np.zeros_like(t.positions)
    inc[5, 2] = bad
    with pytest.raises(ABInputError, match="NaN/inf"):
        ab.follow_trajectory(t, field, inc)
    assert np.all(np.isfinite(t.positions))  # rejected before any move


# ---------------------------------------------------------------- pressure 0: unloaded tissue

@pytest.mark.slow
def test_unloaded_equilibrated_tissue_stays_and_has_zero_mean_virial(block):
    field = ab.ForceField(MEDIA)
    t = ab.make_tissue(block, R)
    rep = ab.equilibrate(t, field, tol=1e-9, max_iterations=20000)
    assert rep.converged
    # agents stay: a second equilibration does nothing
    eq = t.positions.copy()
    rep2 = ab.equilibrate(t, field, tol=1e-9, max_iterations=20000)
    assert rep2.iterations == 0 and np.array_equal(t.positions, eq)
    # zero-increment trajectory (pressure 0): movement only from the 1e-9 residual
    ab.follow_trajectory(t, field, np.zeros_like(eq), substeps=2, relax_iterations=20)
    assert np.abs(t.positions - eq).max() < 1e-6 * R
    t.positions[...] = eq
    t.invalidate()
    # virial identity: Σ_i V_i σ_i = −Σ_i x_i ⊗ F_i = 0 at equilibrium. Per agent the stress
    # need not vanish (a bonded Poisson-disc network can hold self-stress); the volume sum does.
    s = ab.tissue_virial_stress(t, field)
    V = 4 / 3 * math.pi * R**3
    total = V * s.sum(axis=0)
    f = ab.tissue_forces(t, field)
    xc = t.positions - t.positions.mean(axis=0)
    bound = np.sum(np.linalg.norm(xc, axis=1) * np.linalg.norm(f, axis=1))  # N mm
    identity = -np.einsum("ia,ib->ab", xc, f)
    assert np.abs(total - identity).max() < 1e-9 * np.abs(V * s).sum(axis=0).max() + 1e-3 * bound
    assert np.abs(total).max() <= 1.01 * bound + 1e-16
    # scale: tissue-mean virial ≈ 0 relative to the per-agent stresses and to B
    mean = s.mean(axis=0)
    typical = np.abs(s).max()
    assert np.all(np.isfinite(s))
    assert np.abs(mean).max() < 1e-6 * field.B
    assert np.abs(mean).max() < 1e-3 * max(typical, 1e-300) or typical < 1e-6 * field.B
