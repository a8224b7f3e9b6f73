"""Smoke test of `python -m multiscale.experiments.benchmarks --quick`: it runs, and the
JSON / md / png have the documented structure. Timings are not checked."""
import json
import os
import subprocess
import sys

import pytest

from multiscale.experiments import benchmarks

AGENT = ["seeding", "bonds", "forces", "fire", "locate", "interpolation"]


def _run(tmp_path, *args):
    out = tmp_path / "bench" / "benchmarks.json"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "multiscale.experiments.benchmarks", "--quick",
                           "--out", str(out), *args], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads(out.read_text())


@pytest.mark.slow
def test_quick_agent_stages_structure(tmp_path):
    out, res = _run(tmp_path, "--stages", ",".join(AGENT))
    assert out.with_suffix(".md").exists() and out.with_suffix(".png").exists()
    assert set(res["git"]) >= {"commit", "dirty"}
    assert isinstance(res["git"]["dirty"], (bool, type(None)))
    assert res["machine"]["nproc"] >= 1 and len(res["machine"]["loadavg_at_start"]) == 3
    assert res["quick"] is True
    assert list(res["stages"]) == AGENT
    for name, st in res["stages"].items():
        assert st["size"] == "agents"
        rows = st["rows"]
        assert len(rows) == len(benchmarks.QUICK_RADII)
        sizes = [r["agents"] for r in rows]
        assert sizes == sorted(sizes) and sizes[0] > 0
        for r in rows:
            assert r["time_s"] > 0 and r["rate_per_s"] > 0 and len(r["loadavg"]) == 3
        f = st["fit"]
        assert isinstance(f["exponent"], float) and f["points"] == len(rows)
    summ = {s["stage"]: s for s in res["summary"]}
    assert set(summ) == set(AGENT)
    assert all(s["target"] == 1.15 and isinstance(s["met"], bool) for s in summ.values())
    assert "exponent_upper_half" in summ["seeding"]
    assert "locate_and_build_W_s" in res["stages"]["locate"]["rows"][0]
    md = out.with_suffix(".md").read_text()
    assert "| seeding |" in md and "target" in md


@pytest.mark.slow
def test_quick_fe_and_study_structure(tmp_path):
    out, res = _run(tmp_path, "--stages", "fe_newton", "--fe-solvers", "lagged_lu,mumps@500")
    fe = res["stages"]["fe_newton"]
    assert fe["size"] == "dofs" and len(fe["rows"]) == len(benchmarks.FE_QUICK_SIZES)
    for r in fe["rows"]:
        assert r["dofs"] > 0 and r["time_s"] > 0 and r["newton_iterations"] > 0
    assert isinstance(fe["fit"]["exponent"], float)
    assert set(fe["parts_fit"]) == {"assembly_s_per_iteration", "solve_reusing_s_per_iteration",
                                    "factorization_s", "time_s_load_corrected"}
    summ = {s["stage"]: s for s in res["summary"]}
    assert summ["fe_newton"]["target"] == 1.3
    study = res["fe_solver_study"]["variants"]
    assert set(study) == {"lagged_lu", "mumps"}
    assert len(study["mumps"]["rows"]) == 1 and study["mumps"]["rows"][0]["linear_solver"] == "mumps"
    assert "FE linear solver study" in out.with_suffix(".md").read_text()


def test_bad_stage_is_an_error():
    with pytest.raises(SystemExit):
        benchmarks.parse_args(["--stages", "nonsense"])


def test_fit_power_law_recovers_exponent():
    f = benchmarks.fit_power_law([1e3, 1e4, 1e5], [2e-3, 2e-2 * 10 ** 0.2, 2e-1 * 10 ** 0.4])
    assert f["exponent"] == pytest.approx(1.2)
