"""Material validation, the calibration (fe_models.material, fe_models.calibration) and the
calibration commands (multiscale.calibrate)."""

import json

import numpy as np
import pytest

from fe_models import FEInputError, tube_inflation_exact
from fe_models import calibration as cal
from fe_models.material import (load_calibration, make_material, uniaxial_basis,
                                uniaxial_cauchy, validate_coefficients)
from multiscale.calibrate import agents_main, fe_main


@pytest.mark.parametrize("coeffs, what", [([], "N = 0"), ([0.1] * 7, "N = 7"),
                                          ([float("nan")], "finite"), ([-0.01], "positive"),
                                          ([0.0, 1.0], "positive"), ("abc", "numbers")])
def test_bad_coefficients(coeffs, what):
    with pytest.raises(FEInputError, match=what):
        validate_coefficients(coeffs)


def test_d1_from_bulk_shear_ratio():
    m = make_material([0.05, 0.1], bulk_shear_ratio=1000.0)
    assert m.shear_modulus == pytest.approx(0.1)
    assert m.bulk_modulus == pytest.approx(100.0)
    assert m.d1 == pytest.approx(0.02)
    with pytest.raises(FEInputError, match="bulk_shear_ratio"):
        make_material([0.05], bulk_shear_ratio=-1)


def test_uniaxial_response():
    c = [0.03, 0.02, 0.5]
    lam = np.linspace(1.0, 1.4, 9)
    np.testing.assert_allclose(uniaxial_basis(lam, 3) @ c, uniaxial_cauchy(c, lam), rtol=1e-13)
    # small-strain Young's modulus of an incompressible solid: E = 3 mu = 6 C10
    h = 1e-6
    slope = (uniaxial_cauchy(c, 1 + h) - uniaxial_cauchy(c, 1 - h)) / (2 * h)
    assert slope == pytest.approx(6 * c[0], rel=1e-6)


def write_csv(path, lam, sig, header="stretch,stress_mpa"):
    rows = [header] + [f"{float(a)!r},{float(b)!r}" for a, b in zip(lam, sig)]  # plain reprs on numpy 1 and 2
    path.write_text("\n".join(rows) + "\n")
    return path


def test_fit_recovers_coefficients_from_uniaxial_csv(tmp_path):
    truth = [0.02, 0.05, 0.3]
    lam = np.linspace(1.02, 1.5, 12)
    path = write_csv(tmp_path / "u.csv", lam, uniaxial_cauchy(truth, lam))
    data = cal.read_uniaxial_csv(path)
    res = cal.fit(3, uniaxial=data)
    np.testing.assert_allclose(res.coefficients, truth, rtol=1e-8)
    assert res.residual_norm < 1e-10


def test_nonnegative_fit(tmp_path):
    lam = np.linspace(1.02, 1.5, 12)
    sig = uniaxial_cauchy([0.05, -0.04, 0.3], lam)
    res = cal.fit(3, uniaxial=(lam, sig), nonnegative=True)
    assert np.all(res.coefficients >= 0)


def test_inflation_target_fit_reproduces_tube():
    c10 = 0.0354
    ri, ro, _ = tube_inflation_exact([c10], 1.26, 2.32, 0.013332, "free")
    t = cal.InflationTarget(0.013332, 1.26, 2.32, ri, ro, "free")
    res = cal.fit(1, targets=[t])
    assert res.coefficients[0] == pytest.approx(c10, rel=1e-7)


def test_shipped_paper_calibration_is_the_fit_of_the_paper_target():
    data = load_calibration("media_paper")
    t = cal.PAPER_TARGET
    target = cal.InflationTarget(t["pressure_kpa"] * 1e-3, t["reference_inner_radius_mm"],
                                 t["reference_outer_radius_mm"], t["inner_radius_mm"],
                                 t["outer_radius_mm"], "fixed")
    res = cal.fit(1, targets=[target])
    np.testing.assert_allclose(data["coefficients_mpa"], res.coefficients, rtol=1e-6)
    ri, ro, lz = tube_inflation_exact(data["coefficients_mpa"], 1.26, 2.32, 0.013332, "fixed")
    assert abs(ri - 1.47) < 0.005 and abs(ro - 2.43) < 0.015
    assert data["fit"]["residual_norm"] == pytest.approx(res.residual_norm, rel=1e-4)
    assert data["data"]["inflation"][0]["inner_radius_mm"] == 1.47


def test_csv_missing_column_is_one_line_error(tmp_path, capsys):
    bad = write_csv(tmp_path / "bad.csv", [1.1, 1.2], [0.01, 0.02], header="stretch,stress")
    out = tmp_path / "cal.json"
    out.write_text('{"keep": true}')
    code = fe_main(["--uniaxial", str(bad), "--out", str(out)])
    assert code != 0
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "stress_mpa" in err
    assert json.loads(out.read_text()) == {"keep": True}      # earlier output untouched
    with pytest.raises(FEInputError, match="does not exist"):
        cal.read_uniaxial_csv(tmp_path / "none.csv")


def test_cli_writes_calibration(tmp_path, capsys):
    lam = np.linspace(1.02, 1.4, 8)
    path = write_csv(tmp_path / "u.csv", lam, uniaxial_cauchy([0.02, 0.0, 0.1], lam))
    out = tmp_path / "sub" / "media.json"
    assert fe_main(["--uniaxial", str(path), "--paper", "--terms", "3", "--nonnegative",
                    "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["n_terms"] == 3 and len(data["coefficients_mpa"]) == 3
    assert min(data["coefficients_mpa"]) >= 0
    assert "uniaxial" in data["data"] and "inflation" in data["data"]
    assert not list(out.parent.glob(".*tmp*"))
    # a scene can use it by path
    assert load_calibration(str(out))["coefficients_mpa"] == data["coefficients_mpa"]


@pytest.mark.parametrize("main", [fe_main, agents_main])
def test_both_commands_have_help(main, capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0 and "multiscale calibrate" in capsys.readouterr().out


def test_agents_bad_input_is_exit_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "bonds.json"
    assert agents_main(["--radius", "-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("multiscale calibrate: error: ") and "\n" not in err
    assert agents_main(["--out", str(out), "--csv", str(tmp_path / "missing.csv")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"foo": 1}))
    assert agents_main(["--out", str(out), "--material-json", str(bad)]) == 2
    assert not out.exists()
