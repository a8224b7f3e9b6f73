"""Accuracy regression on a coarse mesh: the coupled AB wall against the FE wall.

Coarse scene (2x16x6 hexes) with agents of radius 0.06 mm (~28k agents), ends fixed. The
bounds are loose against what the model reaches (measured 12.6 % circumferential average
inaccuracy, AB outer radius 0.025 mm outside the FE's, with bonds that resist compression)
and tight against the tension-only network this code used before (32 %, 0.038 mm inside):
a change that brings back the soft-in-compression wall fails here.
"""
import json
import subprocess
import sys

import pytest


def _run(tmp_path, *overrides):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "multiscale", "run", "coarse", "--out", str(out), "--no-progress",
                          "--set", "agents.radius_mm=0.06", "--set", "output.items=['summary','bins']",
                          *sum((["--set", o] for o in overrides), [])],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_coupled_wall_matches_fe_on_a_coarse_mesh(tmp_path):
    s = _run(tmp_path)
    circ = s["stress"]["circumferential"]
    assert circ["average_inaccuracy_pct"] < 20.0
    assert circ["ab_mean_mpa"] == pytest.approx(circ["fe_mean_mpa"], rel=0.2)
    assert s["stress"]["radial"]["robust_inaccuracy_pct"] < 30.0   # the AB wall carries the radial compression
    assert s["ab"]["inner_radius_mm"] == pytest.approx(s["fe"]["inner_radius_mm"], abs=1e-9)
    assert abs(s["ab"]["outer_radius_mm"] - s["fe"]["outer_radius_mm"]) < 0.04
    assert s["ab"]["drive"]["converged"]
