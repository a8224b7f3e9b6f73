"""The catalogue of failures (docs/extremes.md, "Failures of a run"): each case ends with its
exit status and one line, and leaves nothing half-written."""
import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from fe_models.exact import _path_pressure, limit_pressure, lumen_pressure, solve_inflation
from multiscale import checks, cli, outdir
from multiscale.atomic import write_json
from multiscale.dryrun import estimate
from multiscale.errors import ResultCheckError
from multiscale.report import table_markdown
from multiscale.scene import builtin_scene_path, load_scene

ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
MEDIA_C10 = 0.03571910771669339


def run_main(capsys, *args):
    """cli.main in this process -> (exit status, stdout, stderr lines)."""
    code = cli.main(list(args))
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


def no_run(monkeypatch, action=None):
    """Replace the computation by `action(stage)` (default: write a summary)."""
    def fake(scene, stage, comm=None, progress=True, verdict=None, restartable=False):
        if action is not None:
            action(stage)
        write_json(stage / "summary.json", {"scene": scene["name"]})
        return {"scene": scene["name"]}
    monkeypatch.setattr("multiscale.pipeline.run_scene", fake)


def strict_json(path):
    def reject(name):
        raise ValueError(f"bare {name} in {path}")
    return json.loads(Path(path).read_text(), parse_constant=reject)


# ----------------------------------------------------------------- results that would be wrong
def test_pressure_above_the_limit_pressure_is_refused_before_the_fe(capsys, tmp_path):
    code, out, err = run_main(capsys, "run", "coarse", "--set", "loading.pressure_kpa=50",
                              "--out", str(tmp_path / "out"), "--no-progress")
    assert code == 3 and len(err) == 1
    assert "exceeds the limit pressure 43.61 kPa" in err[0]
    assert "load_steps" not in err[0] and "cutback" not in err[0]  # they cannot help
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []


def test_limit_pressure_is_the_maximum_of_the_exact_pressure_radius_curve():
    # neo-Hookean, fixed ends: P rises to 2 C10 ln(Ro / Ri) and never reaches it
    limit = limit_pressure([MEDIA_C10], 1.26, 2.32, "fixed")
    assert limit == pytest.approx(2 * MEDIA_C10 * math.log(2.32 / 1.26), rel=1e-9)
    solve_inflation([MEDIA_C10], 1.26, 2.32, 0.999 * limit, "fixed")
    with pytest.raises(ValueError, match="no inflated state"):
        solve_inflation([MEDIA_C10], 1.26, 2.32, 1.001 * limit, "fixed")
    # a softening law has a true limit point: the largest pressure of the sampled curve
    c = [0.02, -0.001]
    limit = limit_pressure(c, 1.26, 2.32, "fixed")
    curve = [lumen_pressure(c, 1.26, 2.32, ri) for ri in np.linspace(1.27, 6.0, 4000)]
    assert limit == pytest.approx(max(curve), rel=1e-6) and limit >= max(curve)
    # a stiffening C60 has no limit
    assert limit_pressure([0.02, 0, 0, 0, 0, 20.0], 1.26, 2.32, "fixed") == math.inf


@pytest.mark.slow
def test_free_end_limit_pressure_is_the_supremum_of_the_zero_axial_force_path():
    free = limit_pressure([MEDIA_C10], 1.26, 2.32, "free")
    path = [_path_pressure([MEDIA_C10], 1.26, 2.32, "free", s)[0] for s in np.geomspace(1.001, 1e4, 60)]
    assert max(path) <= free * (1 + 1e-9) and max(path) == pytest.approx(free, rel=1e-6)


@pytest.mark.parametrize("override, words", [
    ("agents.radius_mm=0.6", "wall thickness 1.06 mm spans 0.88 agent diameters"),
    ("geometry.length_mm=0.05", "tube length 0.05 mm spans 0.25 agent diameters"),
    ("analysis.bin_mm=0.1", "analysis.bin_mm = 0.1 is smaller than one agent diameter"),
    ("analysis.min_bin_count=1000000", "no bin would be compared"),
])
def test_agents_too_coarse_for_the_bins_are_refused_before_the_fe(capsys, tmp_path, override, words):
    code, out, err = run_main(capsys, "run", "coarse", "--set", override, "--out", str(tmp_path / "out"))
    assert code == 3 and len(err) == 1 and words in err[0], err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("override, words", [
    ("agents.bond_compression=none", "was fitted with bond_compression 'odd'"),
    ("coupling.lumen_depth_mm=2.0", "coupling.lumen_depth_mm = 2 fixes every agent"),
])
def test_contradictory_agent_settings_are_refused_before_the_fe(capsys, tmp_path, monkeypatch, override, words):
    monkeypatch.setattr("multiscale.pipeline.run_fe", lambda *a: pytest.fail("the FE stage ran"))
    code, out, err = run_main(capsys, "run", "coarse", "--set", override, "--out", str(tmp_path / "out"))
    assert code == 2 and len(err) == 1 and words in err[0], err
    assert list(tmp_path.iterdir()) == []


def _history(displacement):
    nodes = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)], dtype=float)
    d = np.stack([np.zeros_like(nodes), displacement(nodes)])
    return SimpleNamespace(nodes=nodes, cells=np.arange(8)[None, :], displacement=d, n_steps=2,
                           pressure_mpa=np.array([0.0, 0.01]), inner_radius_mm=np.array([1.0, 1.1]))


def test_det_f_at_the_gauss_points_is_exact_and_distorted_elements_fail():
    F = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 1.2]])
    h = _history(lambda x: x @ (F - np.eye(3)).T)
    det = checks.det_f_at_gauss_points(h.nodes, h.cells, h.displacement[1])
    assert np.allclose(det, np.linalg.det(F), rtol=1e-13)
    checks.check_fe_history(h, checks.Verdict())  # within the limits: passes
    inverted = _history(lambda x: np.where(x[:, :1] > 0.5, [[-1.5, 0, 0]], 0.0))
    with pytest.raises(ResultCheckError, match="det F from -0.5"):
        checks.check_fe_history(inverted, checks.Verdict())
    crushed = _history(lambda x: x * [-0.9, 9.0, 0.0])  # det F = 1, stretches 0.1 and 10
    with pytest.raises(ResultCheckError, match="principal stretches from 0.1 to 10"):
        checks.check_fe_history(crushed, checks.Verdict())
    kept = checks.Verdict(allow_unconverged=True, stream=sys.stdout)
    checks.check_fe_history(crushed, kept)
    assert len(kept.warnings) == 1 and "over-distorted" in kept.warnings[0]


def test_an_unconverged_stage_fails_or_is_kept_as_a_warning(capsys):
    reports = {"the final equilibration": ({"converged": False, "iterations": 10, "max_force_ratio": 0.5},
                                           "coupling.equilibrium_tol")}
    with pytest.raises(ResultCheckError, match="did not converge.*coupling.max_iterations.*equilibrium_tol"):
        checks.check_convergence(reports, checks.Verdict())
    kept = checks.Verdict(allow_unconverged=True)
    checks.check_convergence(reports, kept)
    assert capsys.readouterr().err.startswith("multiscale: warning: the final equilibration did not converge")


@pytest.mark.slow
def test_unconverged_equilibration_is_exit_3_or_kept_marked(capsys, tmp_path):
    args = ["run", "coarse", "--set", "coupling.max_iterations=10", "--no-progress"]
    code, out, err = run_main(capsys, *args, "--out", str(tmp_path / "a"))
    assert code == 3 and len(err) == 1 and "did not converge" in err[0], err
    assert not (tmp_path / "a").exists()
    code, out, err = run_main(capsys, *args, "--out", str(tmp_path / "b"), "--allow-unconverged")
    assert code == 0 and all(line.startswith("multiscale: warning: ") for line in err)
    summary = strict_json(tmp_path / "b" / "summary.json")
    assert list(summary)[0] == "warnings" and "did not converge" in summary["warnings"][0]
    assert (tmp_path / "b" / "table.md").read_text().startswith("**Warning: ")


@pytest.mark.slow
def test_collapsed_fe_state_is_kept_only_marked(capsys, tmp_path):
    """1e5 kPa: beyond the limit pressure; kept, the FE collapses the lumen (0.005 mm): both said."""
    code, out, err = run_main(capsys, "run", "coarse", "--set", "loading.pressure_kpa=1e5", "--set",
                              'output.items=["summary"]', "--out", str(tmp_path / "o"),
                              "--allow-unconverged", "--no-progress")
    assert code == 0
    warnings = strict_json(tmp_path / "o" / "summary.json")["warnings"]
    assert "limit pressure" in warnings[0] and "lumen shrank" in warnings[1]
    assert err == [f"multiscale: warning: {w}" for w in warnings]


# -------------------------------------------------------------------------- output folders
def test_overwrite_refuses_a_folder_that_is_not_a_run_output(capsys, tmp_path, monkeypatch):
    no_run(monkeypatch)
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("years of work")
    (out / "summary.json").write_text('{"chapters": 1}')  # not a run's summary
    code, _, err = run_main(capsys, "run", "coarse", "--out", str(out), "--overwrite")
    assert code == 2 and len(err) == 1 and str(out) in err[0] and "not the output of a multiscale run" in err[0]
    assert (out / "chapter1.tex").read_text() == "years of work"


def test_overwrite_replaces_a_run_output_and_an_empty_folder(capsys, tmp_path, monkeypatch):
    no_run(monkeypatch)
    out = tmp_path / "out"
    out.mkdir()
    assert run_main(capsys, "run", "coarse", "--out", str(out), "--overwrite")[0] == 0
    assert (out / outdir.RUN_MARKER).is_file()
    (out / "old.txt").write_text("x")
    assert run_main(capsys, "run", "coarse", "--out", str(out), "--overwrite")[0] == 0
    assert not (out / "old.txt").exists() and (out / "summary.json").exists()
    (out / outdir.RUN_MARKER).unlink()  # a run made before the marker: its summary marks it
    write_json(out / "summary.json", {"scene": "coarse", "fe": {}})
    assert run_main(capsys, "run", "coarse", "--out", str(out), "--overwrite")[0] == 0


def test_stale_staging_folders_of_dead_runs_are_removed_and_said(capsys, tmp_path, monkeypatch):
    no_run(monkeypatch)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = [tmp_path / f".a.staging-{dead.pid}", tmp_path / f".b.old-{dead.pid}"]
    alive = tmp_path / f".c.staging-{os.getppid()}"
    orphan = tmp_path / f".gone.old-{dead.pid}"  # killed between the two renames: the only copy
    resumable = tmp_path / f".d.staging-{dead.pid}"  # a killed run that --resume can continue
    own = tmp_path / f".new.staging-{dead.pid}"  # the new run's own killed predecessor
    for path in [*stale, alive, orphan, resumable, own]:
        path.mkdir()
    for path in (resumable, own):
        (path / outdir.RESUME_RECORD).write_text("{}")
    stale.append(own)
    (tmp_path / "b").mkdir()
    code, out, _ = run_main(capsys, "run", "coarse", "--out", str(tmp_path / "new"))
    assert code == 0
    assert all(not p.exists() and f"removed {p}" in out for p in stale)
    assert alive.exists() and orphan.exists()
    assert resumable.exists() and f"kept {resumable}" in out and "--resume" in out


def test_read_only_output_folder_is_one_line_exit_2(capsys, tmp_path, monkeypatch):
    no_run(monkeypatch)
    if os.geteuid() == 0:
        out = Path("/sys/multiscale-out")  # not writable even for root
    else:
        (tmp_path / "ro").mkdir(mode=0o555)
        out = tmp_path / "ro" / "out"
    code, _, err = run_main(capsys, "run", "coarse", "--out", str(out))
    assert code == 2 and len(err) == 1 and "not writable" in err[0] and "choose another --out" in err[0], err


def test_out_is_a_file_is_exit_2(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run_main(capsys, "run", "coarse", "--out", str(f))
    assert code == 2 and len(err) == 1 and "not a folder" in err[0]
    code, _, err = run_main(capsys, "run", "coarse", "--out", str(f / "sub"))
    assert code == 2 and len(err) == 1 and err[0].startswith("multiscale: error: "), err


def test_pressurization_given_a_file_as_out_is_exit_2(capsys, tmp_path):
    from multiscale.experiments import pressurization
    f = tmp_path / "file"
    f.write_text("x")
    code = pressurization.main(["--scale", "coarse", "--out", str(f), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == [f"pressurization: error: --out {f} exists and is not a folder"]


@pytest.mark.parametrize("exc, status, words", [
    (MemoryError(), 2, "out of memory"),
    (OSError(errno.ENOSPC, "No space left on device", "summary.json"), 2, "no space left on the device"),
    (KeyboardInterrupt(), 130, "interrupted"),
])
def test_resource_failures_and_ctrl_c_are_one_line_and_remove_the_staging(capsys, tmp_path, monkeypatch,
                                                                          exc, status, words):
    def fail(stage):
        (stage / "half.h5").write_text("half")
        raise exc
    no_run(monkeypatch, fail)
    code, _, err = run_main(capsys, "run", "coarse", "--out", str(tmp_path / "out"))
    assert code == status and len(err) == 1 and words in err[0], err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_sigterm_is_one_line_exit_143_and_removes_the_staging(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "multiscale", "run", "coarse", "--no-progress", "--out",
                             str(tmp_path / "out")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV)
    deadline = time.monotonic() + 300
    while not list(tmp_path.glob(".out.staging-*")) and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(2.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "multiscale: terminated (SIGTERM); nothing was written to --out"
    assert list(tmp_path.iterdir()) == []


def test_memory_estimate_above_the_available_memory_is_refused_unless_forced(capsys, tmp_path, monkeypatch):
    code, _, err = run_main(capsys, "run", "coarse", "--set", "agents.radius_mm=0.005", "--out", str(tmp_path / "o"))
    assert code == 2 and len(err) == 1 and "GiB" in err[0] and "--force" in err[0]
    monkeypatch.setattr(checks, "available_memory_bytes", lambda: 1.0)
    checks.check_memory(load_scene("coarse"), force=True)  # --force: tried anyway


def test_dry_run_estimate_grows_with_the_bond_cutoff_and_the_bins(capsys):
    base = estimate(load_scene("coarse"))
    wide = estimate(load_scene("coarse", ["agents.bond_cutoff=1000"]))
    # (1000 / 1.5)^3 more neighbours than agents: every agent bonds with every other
    assert wide["bonds"] == pytest.approx(base["agents"] * (base["agents"] - 1) / 2, rel=1e-3)
    assert wide["ab_seconds"] > 100 * base["ab_seconds"] and wide["memory_gib"] > base["memory_gib"] + 0.5
    tiny = estimate(load_scene("coarse", ["analysis.bin_mm=1e-6"]))
    assert tiny["memory_gib"] > 1e5
    code, _, err = run_main(capsys, "run", "coarse", "--set", "analysis.bin_mm=1e-6", "--out", "/nonexistent/o")
    assert code == 2 and len(err) == 1 and "GiB" in err[0]


# ------------------------------------------------------------------- model only what is asked
def test_dry_run_needs_no_out(capsys):
    code, out, err = run_main(capsys, "run", "coarse", "--dry-run")
    assert code == 0 and "192 hex cells" in out
    code, _, err = run_main(capsys, "run", "coarse")
    assert code == 2 and "--out" in err[0]


def test_empty_scene_file_is_the_default_scene(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    a, b = load_scene(empty), load_scene("default")
    for scene in (a, b):
        scene.pop("name"), scene.pop("_source")
    assert a == b


@pytest.mark.slow
def test_fe_only_scene_runs_no_agents(capsys, tmp_path):
    code, out, _ = run_main(capsys, "run", "coarse", "--set", 'output.items=["summary"]',
                            "--out", str(tmp_path / "o"), "--no-progress")
    assert code == 0
    summary = strict_json(tmp_path / "o" / "summary.json")
    assert "fe" in summary and "ab" not in summary and "stress" not in summary
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [outdir.RUN_MARKER, "resume.json",
                                                                 "scene.resolved.toml", "summary.json"]


def test_scenes_lists_size_and_estimated_time(capsys):
    assert cli.main(["scenes"]) == 0
    lines = capsys.readouterr().out.splitlines()
    coarse = next(line for line in lines if line.startswith("coarse "))
    assert coarse.split()[1:3] == ["192", f"{estimate(load_scene('coarse'))['agents']:,}"]
    assert coarse.endswith("s")


def test_coarse_scene_says_its_first_run_compiles():
    assert "Numba" in builtin_scene_path("coarse").read_text().split("name =")[0]


# ---------------------------------------------------------------------------------- smaller
def test_calibrate_help_works(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["calibrate", "--help"])
    assert exit_.value.code == 0 and "multiscale calibrate fe --help" in capsys.readouterr().out


def test_summary_json_never_holds_bare_nan(tmp_path):
    write_json(tmp_path / "s.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": np.float64("nan")}})
    assert strict_json(tmp_path / "s.json") == {"a": None, "b": [1.0, None], "c": {"d": None}}


def test_table_title_names_the_scene_pressure_and_the_warnings():
    stress = {c: {"fe_mean_mpa": 0.0, "ab_mean_mpa": 0.0, "average_inaccuracy_pct": float("nan"),
                  "robust_inaccuracy_pct": float("nan")} for c in ("circumferential", "radial", "axial")}
    radii = {"fe_inner": 1.26, "fe_outer": 2.32, "ab_inner": 1.26, "ab_outer": 2.32}
    text = table_markdown(stress, radii, "fixed", 6.666)
    assert "6.666 kPa (50 mmHg)" in text and "100 mmHg" not in text.split("\n")[0]
    kept = table_markdown(stress, radii, "fixed", 13.332, ["not converged"])
    assert kept.splitlines()[0] == "**Warning: not converged**" and "13.332 kPa (100 mmHg)" in kept


@pytest.mark.slow
def test_pressure_zero_is_not_a_failure_and_writes_strict_json(capsys, tmp_path):
    code, out, err = run_main(capsys, "run", "coarse", "--set", "loading.pressure_kpa=0",
                              "--out", str(tmp_path / "o"), "--no-progress")
    assert code == 0, err
    summary = strict_json(tmp_path / "o" / "summary.json")
    assert "warnings" not in summary and summary["fe"]["inner_radius_mm"] == pytest.approx(1.26)
