"""Bond calibration: target curve, boundary stress vs volume-consistent virial, CLI errors."""
import numpy as np
import pytest

from ab_models import calibration as cal
from ab_models.forcefield import ForceField


def test_uniaxial_target_neo_hookean_and_polynomial():
    lam = np.linspace(1, 1.3, 7)
    assert np.allclose(cal.uniaxial_cauchy_stress([0.035], lam), 2 * 0.035 * (lam ** 2 - 1 / lam), rtol=1e-14)
    # two-term polynomial against a finite-difference dW/dI1
    c = [0.02, 0.3]
    i1 = lam ** 2 + 2 / lam
    h = 1e-6
    w = lambda x: c[0] * (x - 3) + c[1] * (x - 3) ** 2  # noqa: E731
    dw = (w(i1 + h) - w(i1 - h)) / (2 * h)
    assert np.allclose(cal.uniaxial_cauchy_stress(c, lam), 2 * (lam ** 2 - 1 / lam) * dw, rtol=1e-8, atol=1e-14)


@pytest.mark.slow
def test_boundary_stress_equals_volume_consistent_virial():
    block = cal.make_block(size=(0.3, 0.16, 0.16), radius=0.015, cutoff=1.5, seed=1)
    field = ForceField([0.1, 0, 0, 0, 0, 50.0])
    res = cal.run_uniaxial(block, field, [1.0, 1.1, 1.2], tol=1e-4, basis=True)
    assert all(res["converged"])
    s = np.array(res["stress_mpa"])
    v = np.array(res["virial_volume_xx_mpa"])
    bound = np.array(res["virial_bound_mpa"])
    assert s[2] > s[1] > 0
    # virial theorem: they differ only by the grips' thickness over the length
    assert np.all(np.abs(v - s)[1:] <= bound[1:] + 1e-9)
    # the linear basis reproduces the reaction at fixed configuration
    assert np.allclose(res["H"] + res["G"] @ field.coefficients[0], res["stress_mpa"], rtol=1e-9, atol=1e-12)


def test_target_curves_match_closed_forms():
    """Neo-Hookean: uniaxial 2 C10 (l^2 - 1/l), plane strain / pure shear 2 C10 (l^2 - l^-2)."""
    from ab_models.calibration import TARGETS
    lam = np.linspace(1.0, 1.3, 7)
    c10 = 0.0357
    np.testing.assert_allclose(TARGETS["uniaxial"]([c10], lam), 2 * c10 * (lam**2 - 1 / lam), rtol=1e-14)
    for mode in ("plane_strain", "pure_shear"):
        np.testing.assert_allclose(TARGETS[mode]([c10], lam), 2 * c10 * (lam**2 - lam**-2), rtol=1e-14)


@pytest.mark.slow
def test_pure_shear_block_follows_the_prescribed_kinematics():
    from ab_models.calibration import make_block, run_uniaxial
    from ab_models import ForceField
    block = make_block(size=(0.3, 0.2, 0.2), radius=0.015, rest_length="initial")
    field = ForceField([0.18, 0, 0, 0, 0, 0], rest_length="initial")
    res = run_uniaxial(block, field, [1.0, 1.1], tol=1e-2, mode="pure_shear")
    y = block.tissue.positions[:, 1]
    y0 = block.seeded[:, 1]
    # the y extent of the block shrinks to 1/lambda (grips carried affinely)
    assert np.ptp(y) == pytest.approx(np.ptp(y0) / 1.1, rel=0.02)
    assert res["area_mm2"][1] == pytest.approx(res["area_mm2"][0] / 1.1, rel=1e-12)
    assert res["stress_mpa"][1] > 0
    # the stress is the deviatoric sigma_xx - sigma_yy; the held y faces carry a reaction
    assert res["stress_mpa"][1] == pytest.approx(res["sigma_xx_mpa"][1] - res["sigma_yy_mpa"][1], rel=1e-12)


@pytest.mark.slow
def test_volumetric_term_calibrates_linearly_in_pure_shear():
    """With the volumetric term (K fixed) the test's stress is still H + G c: H carries the
    Hertz and volumetric reactions, G the bond terms; in pure shear (J = 1 imposed) the
    volumetric term adds almost nothing to sigma_xx - sigma_yy."""
    block = cal.make_block(size=(0.3, 0.16, 0.16), radius=0.015, cutoff=1.5, seed=2, rest_length="initial")
    vol = 0.3 * 0.16 * 0.16 / block.tissue.n_agents
    kw = dict(rest_length="initial", bond_compression="odd")
    with_k = ForceField([0.2, 0, 0, 0, 0, 0], volume_modulus=1.0, agent_volume=vol, **kw)
    res = cal.run_uniaxial(block, with_k, [1.0, 1.1], tol=1e-4, basis=True, mode="pure_shear")
    assert all(res["converged"])
    assert np.allclose(res["H"] + res["G"] @ with_k.coefficients[0], res["stress_mpa"], rtol=1e-9, atol=1e-12)
    plain = cal.run_uniaxial(block, ForceField([0.2, 0, 0, 0, 0, 0], **kw), [1.0, 1.1], tol=1e-4, mode="pure_shear")
    assert res["stress_mpa"][1] == pytest.approx(plain["stress_mpa"][1], rel=0.1)


@pytest.mark.slow
def test_bonds_resisting_compression_calibrate_linearly():
    """With bond_compression "odd" the block's reaction is still linear in c_k (one NNLS
    solve per fit), and the stress-free block (rest length "initial") starts unloaded."""
    block = cal.make_block(size=(0.3, 0.16, 0.16), radius=0.015, cutoff=1.5, seed=2, rest_length="initial")
    field = ForceField([0.2, 0, 0, 0, 0, 50.0], rest_length="initial", bond_compression="odd")
    res = cal.run_uniaxial(block, field, [1.0, 1.1], tol=1e-4, basis=True, mode="plane_strain")
    assert all(res["converged"])
    s = np.array(res["stress_mpa"])
    assert abs(s[0]) < 1e-3 * s[1] and s[1] > 0
    assert np.allclose(res["H"] + res["G"] @ field.coefficients[0], res["stress_mpa"], rtol=1e-9, atol=1e-12)
