"""Trade-off study helpers (no runs): bins meet by grid index, budgets pick the cheapest
setting within the error, bad --reuse arguments are refused."""
import pytest

from multiscale.experiments import tradeoff as tr


def _bins(x0, values):
    return [{"x_mm": f"{x0 + 0.32 * i:.4f}", "r_mm": "1.6000", "ab_count": "5",
             "ab_circumferential_mpa": str(v)} for i, v in enumerate(values)]


def test_bins_meet_by_index_across_meshes():
    a = _bins(0.16, [1.0, 2.0, 3.0])
    b = _bins(0.1601, [1.1, 2.2, 3.3])  # a different mesh: bin centres micrometres apart
    assert tr.binned_error(a, b, "circumferential") == pytest.approx(100 * 0.6 / 6.6)


def test_recommendations_pick_cheapest_within_budget():
    rows = [{"knob": "radius", "value": v, "circ_err_pct": e, "wall_s": w, "peak_rss_mib": 1.0,
             "is_reference": ref}
            for v, e, w, ref in [("0.06", 30.0, 10, False), ("0.03", 8.0, 100, False),
                                 ("0.0225", 4.0, 300, False), ("0.015", 0.0, 1000, True)]]
    recs = {r["budget_pct"]: r for r in tr.recommendations(rows)}
    assert recs[20.0]["value"] == "0.03" and recs[5.0]["value"] == "0.0225"
    assert recs[2.0]["value"] == "0.015" and recs[5.0]["wall_fraction_of_finest"] == pytest.approx(0.3)
    assert "0.0225" in tr.markdown([dict(r, agents=1, fe_dofs=1, fe_inner_err_pct=0, axial_err_pct=0,
                                         ab_outer_err_mm=0, circ_vs_fe_pct=0) for r in rows],
                                   tr.recommendations(rows))


def test_reuse_argument_errors(tmp_path, capsys):
    assert tr.main(["--reuse", "radius0.015", "--results", str(tmp_path)]) == 2
    assert tr.main(["--reuse", "radius:0.7=" + str(tmp_path), "--results", str(tmp_path)]) == 2
    assert tr.main(["--reuse", f"radius:0.015={tmp_path}", "--results", str(tmp_path)]) == 2
    assert "no summary.json" in capsys.readouterr().err
    assert not (tmp_path / "tradeoff.json").exists()
