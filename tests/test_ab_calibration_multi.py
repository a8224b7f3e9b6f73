"""Multi-test bond calibration: the monotone coefficient rule, the equibiaxial test, the
weighted fit, the per-scene calibration cache and the virial's exactness for affine
deformation."""
import json

import numpy as np
import pytest

import ab_models as ab
from ab_models import calibration as cal
from ab_models.errors import ABInputError
from ab_models.forcefield import ForceField, monotone_violation
from ab_models.reference import total_energy_np
from multiscale import bond_parameters as bp
from multiscale.errors import SceneError
from multiscale.scene import load_scene

CONCAVE = [0.2, -0.3, 0.2, 0, 0, 0]  # p(x) = 0.2 x - 0.3 x^2 + 0.2 x^3: p' = 0.2 - 0.6 x + 0.6 x^2 > 0


def test_monotone_rule_admits_negative_coefficients_only_when_the_force_stays_monotone():
    assert monotone_violation(CONCAVE) == 0.0
    with pytest.raises(ABInputError, match=">= 0"):
        ForceField(CONCAVE)
    f = ForceField(CONCAVE, coefficient_rule="monotone")
    assert f.coefficients[0, 1] == -0.3
    with pytest.raises(ABInputError, match="non-decreasing"):
        ForceField([0.1, -0.5, 0, 0, 0, 0], coefficient_rule="monotone")  # p' < 0 from x = 0.1
    with pytest.raises(ABInputError, match="rule"):
        ForceField([0.1], coefficient_rule="convex")


def test_monotone_fit_follows_a_concave_law_the_nonnegative_one_cannot():
    x = np.linspace(0.01, 0.3, 20)
    p, _ = ab.forcefield.bond_law_rows(x)
    target = p @ np.array(CONCAVE)
    c_nn = cal.solve_bond_law(p, target, "nonnegative")
    c_mo = cal.solve_bond_law(p, target, "monotone")
    assert np.all(c_nn >= 0) and monotone_violation(c_mo) == 0.0
    err_nn, err_mo = np.abs(p @ c_nn - target).max(), np.abs(p @ c_mo - target).max()
    assert err_mo < 0.1 * err_nn and err_mo < 1e-3 * target.max()


def test_equibiaxial_target_is_the_neo_hookean_closed_form():
    lam = np.linspace(1.0, 1.3, 7)
    assert np.allclose(cal.equibiaxial_cauchy_stress([0.035], lam), 2 * 0.035 * (lam ** 2 - lam ** -4), rtol=1e-14)


def test_stretch_weights_are_relative_and_favour_the_scene_range():
    w = cal.stretch_weights([1.0, 1.1, 1.2, 1.3], [0.0, 1.0, 2.0, 3.0], (1.0, 1.2))
    assert np.allclose(w, [1 / 0.75, 1.0, 0.5, 0.25 / 3])


@pytest.mark.slow
def test_equibiaxial_block_stretches_both_in_plane_axes():
    block = cal.make_block(size=(0.3, 0.2, 0.16), radius=0.015, seed=1, rest_length="initial")
    field = ForceField([0.15], rest_length="initial", bond_compression="odd")
    res = cal.run_uniaxial(block, field, [1.0, 1.1], tol=1e-3, mode="equibiaxial")
    y = block.tissue.positions[:, 1]
    assert np.ptp(y) / np.ptp(block.seeded[:, 1]) == pytest.approx(1.1, abs=0.02)
    assert res["stress_mpa"][1] > 0 and res["lateral_stretch_z"][1] < 1.0
    assert cal.volume_ratio(res, "equibiaxial")[1] == pytest.approx(1.1 ** 2 * res["lateral_stretch_z"][1])


@pytest.mark.slow
@pytest.mark.parametrize("volume_modulus", [0.0, 0.5])
def test_virial_is_exact_for_affine_deformation(volume_modulus):
    """sum_i V_i sigma_i = dE/dF F^T for x = F X: the virial of an affinely deformed block
    is the continuum (Cauchy-Born) stress of its energy, bonds, repulsion and volumetric term."""
    block = cal.make_block(size=(0.12, 0.09, 0.09), radius=0.015, seed=2, rest_length="initial")
    t = block.tissue
    x0, rad, bonds, rest = t.positions.copy(), t.radius.copy(), t.bonds(), t.bond_rest_pairs()
    coef = np.array([0.15, 0, 0.5, 0, 0, 0])
    v = 0.12 * 0.09 * 0.09 / t.n_agents
    kw = dict(rest_length=rest, volume_modulus=volume_modulus, agent_volume=v, reference_positions=x0)
    F = np.array([[1.08, 0.02, 0.0], [0.01, 0.93, 0.03], [0.0, 0.0, 1.02]])

    def energy(G):
        return total_energy_np(x0 @ G.T, rad, bonds, coef, 0.2, rest, True, volume_modulus, v, x0)
    dEdF = np.zeros((3, 3))
    h = 1e-6
    for a in range(3):
        for b in range(3):
            e = np.zeros((3, 3))
            e[a, b] = h
            dEdF[a, b] = (energy(F + e) - energy(F - e)) / (2 * h)
    s = ab.virial_stress(x0 @ F.T, rad, bonds, coef, B=0.2, volume=v, bond_compression="odd", **kw)
    total = v * s.sum(axis=0)
    assert np.allclose(total, dEdF @ F.T, rtol=1e-5, atol=1e-6 * np.abs(total).max())


def _scene(tmp_path, monkeypatch, **agents):
    monkeypatch.setenv("MULTISCALE_CALIBRATION_CACHE", str(tmp_path / "cache"))
    return load_scene("coarse", [f"agents.{k}={v}" for k, v in agents.items()])


def test_auto_calibration_is_cached_by_radius(tmp_path, monkeypatch):
    calls = []

    def fake(material, **kw):
        calls.append(kw["radius"])
        return {"coefficients_mpa": [0.1 * kw["radius"] / 0.06, 0, 0, 0, 0, 0], "coefficient_rule": kw["rule"],
                "volume_modulus_mpa": 1.0, "bond_compression": kw["bond_compression"],
                "rest_length": kw["rest_length"]}
    monkeypatch.setattr(bp, "calibrate_tests", fake)
    s1 = _scene(tmp_path, monkeypatch, calibration="auto", radius_mm=0.06)
    c1, k1 = bp.bond_parameters(s1)
    c1b, _ = bp.bond_parameters(s1)
    assert calls == [0.06] and k1 == 1.0 and np.array_equal(c1, c1b)
    s2 = _scene(tmp_path, monkeypatch, calibration="auto", radius_mm=0.045)
    c2, _ = bp.bond_parameters(s2)
    assert calls == [0.06, 0.045] and c2[0] == pytest.approx(0.075)
    files = sorted((tmp_path / "cache").glob("*.json"))
    assert len(files) == 2
    prov = json.loads(files[0].read_text())["provenance"]["key"]
    assert {"radius_mm", "min_distance_mm", "seeding", "bond_cutoff", "rest_length", "bond_compression",
            "material_C_i0_mpa", "coefficient_rule", "code_sha256"} <= set(prov)
    assert bp.bond_coefficient_rule(s2) == "nonnegative"
    s3 = _scene(tmp_path, monkeypatch, calibration="auto_monotone", radius_mm=0.045)
    bp.bond_parameters(s3)
    assert len(calls) == 3 and bp.bond_coefficient_rule(s3) == "monotone"


def test_monotone_calibration_file_is_read_and_checked(tmp_path, monkeypatch):
    path = tmp_path / "m.json"
    record = {"coefficients_mpa": CONCAVE, "coefficient_rule": "monotone", "bond_compression": "odd",
              "rest_length": "initial", "volume_modulus_mpa": 1.0}
    path.write_text(json.dumps(record))
    scene = _scene(tmp_path, monkeypatch, calibration=str(path))
    assert bp.bond_parameters(scene)[0][1] == -0.3
    assert bp.bond_coefficient_rule(scene) == "monotone"
    path.write_text(json.dumps(dict(record, coefficients_mpa=[0.1, -0.5, 0, 0, 0, 0])))
    with pytest.raises(SceneError, match="monotone"):
        bp.bond_parameters(scene)
    path.write_text(json.dumps(dict(record, coefficient_rule="nonnegative")))
    with pytest.raises(SceneError, match=">= 0"):
        bp.bond_parameters(scene)


def test_bias_and_noise_split_the_per_bin_error():
    from multiscale.experiments.error_attribution import bias_noise, radial_profile
    fe = np.ones((4, 3, 3))
    fe[..., 1] = -2.0
    mask = np.ones((4, 3), bool)
    ab0, ab1 = 0.9 * fe, 0.9 * fe
    ab0[..., 0] += 0.05
    ab1[..., 0] -= 0.05
    out = bias_noise([(fe, ab0, mask), (fe, ab1, mask)])
    assert out["circumferential"]["bias_pct"] == pytest.approx(-10.0)
    assert out["circumferential"]["noise_pct"] == pytest.approx(5.0)
    # (AB - FE) / |FE|: + for a compressive component that the AB carries less of
    assert out["radial"]["bias_pct"] == pytest.approx(10.0) and out["radial"]["noise_pct"] == pytest.approx(0.0)
    ab = fe.copy()
    ab[:, 0, 0] = 1.2  # lumen row 20 % high, the rest exact
    prof = radial_profile(fe, ab, mask)
    assert prof[0][0] == pytest.approx(20.0) and prof[1][0] == prof[2][0] == 0.0


@pytest.mark.parametrize("name", ["media_paper_bonds_multi", "media_paper_bonds_multi_k3", "media_paper_bonds_multi_k10"])
def test_shipped_multi_test_calibrations_carry_their_provenance(name, tmp_path, monkeypatch):
    scene = _scene(tmp_path, monkeypatch, calibration=name)
    c, k = bp.bond_parameters(scene)
    data = json.loads(bp.bond_calibration_path(name).read_text())
    assert data["mode"] == "multi" and c[0] > 0 and k == data["volume_modulus_mpa"] > 0
    assert {t["mode"] for t in data["tests"]} == {"plane_strain", "uniaxial", "equibiaxial"}
    assert data["provenance"]["key"]["radius_mm"] > 0
