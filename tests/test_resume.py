"""Restart (`multiscale run --resume OUT`) and the checksums of the HDF5 outputs.

A run killed (SIGKILL, through the MULTISCALE_KILL_AT test hook of `multiscale.resume`) at
five points and resumed gives the same summary.json as an uninterrupted run in every value
but the times; a bad --resume is one line and exit 2; a flipped byte in fe_history.h5,
agents.h5 or a checkpoint is an input error naming the file."""
import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
from petsc4py import PETSc

import ab_models
import coupling
from multiscale import cli, resume
from test_fe_mpi import mpirun_command

#: keys of summary.json that are measured times or memory, not model results
#: what differs between two runs of the same model: times, and the provenance's command line
#: and clock (the rest of the provenance, the resolved scene included, must be equal)
TIMING = ("s_per_newton_iteration", "timings", "peak_rss_mib", "command", "started_utc", "ended_utc")
#: the coarse scene with a checkpoint every 50 iterations of its ~170-iteration final equilibration
SETS = ["--set", "coupling.checkpoint_every=50"]
KILLS = ["fe_step:1", "fe_done", "drive_step:1", "equilibrate:2", "write"]


def results(summary):
    """summary.json without times (keys ending in _s, TIMING)."""
    if isinstance(summary, dict):
        return {k: results(v) for k, v in summary.items() if not (k.endswith("_s") or k in TIMING)}
    if isinstance(summary, list):
        return [results(v) for v in summary]
    return summary


def flat(summary, prefix=""):
    """{path: value} of the leaves of a JSON document."""
    if isinstance(summary, dict):
        return {k: v for key, val in summary.items() for k, v in flat(val, f"{prefix}/{key}").items()}
    if isinstance(summary, list):
        return {k: v for i, val in enumerate(summary) for k, v in flat(val, f"{prefix}[{i}]").items()}
    return {prefix: summary}


def multiscale(*args, kill=None, ranks=1):
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    env.pop(resume.KILL_ENV, None)
    if kill:
        env[resume.KILL_ENV] = kill
    cmd = [sys.executable, "-m", "multiscale", *args, "--no-progress"]
    if ranks > 1:
        names = [name for name in (resume.KILL_ENV, "NUMBA_NUM_THREADS") if name in env]
        cmd = mpirun_command(ranks) + [arg for name in names for arg in ("-x", name)] + cmd
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)


#: whether an FE ramp repeats itself bit for bit here: with Debian 12's PETSc 3.18 / MUMPS 5.5
#: it does; with Debian 13's PETSc 3.22 / MUMPS 5.7 two uninterrupted runs sometimes differ
#: (~4e-13 in the FE radii, one Newton iteration): there a resumed run is compared to 1e-9
FE_REPRODUCIBLE = PETSc.Sys.getVersion() < (3, 20, 0)


def assert_resumed_equals(resumed: dict, whole: dict, what: str) -> None:
    """Bit for bit where the FE is reproducible; otherwise every float to 1e-9 relative and
    every integer but the solvers' iteration counters equal."""
    if FE_REPRODUCIBLE:
        assert resumed == whole, what
        return
    a, r = flat(whole), flat(resumed)
    assert r.keys() == a.keys(), what
    for key, value in a.items():
        if isinstance(value, float):
            assert r[key] == pytest.approx(value, rel=1e-9, abs=1e-15), (what, key)
        elif not any(w in key for w in ("iteration", "krylov", "setups", "rebuilds")):
            assert r[key] == value, (what, key)


@pytest.mark.slow
def test_killed_runs_resume_to_the_uninterrupted_summary(tmp_path):
    whole = multiscale("run", "coarse", "--out", str(tmp_path / "whole"), *SETS)
    assert whole.returncode == 0, whole.stderr
    expected = results(json.loads((tmp_path / "whole" / "summary.json").read_text()))
    for kill in KILLS:
        out = tmp_path / kill.replace(":", "-")
        killed = multiscale("run", "coarse", "--out", str(out), *SETS, kill=kill)
        assert killed.returncode == -9, (kill, killed.stderr)
        assert not out.exists() and len(list(tmp_path.glob(f".{out.name}.staging-*"))) == 1
        resumed = multiscale("run", "--resume", str(out))
        assert resumed.returncode == 0, (kill, resumed.stderr)
        assert_resumed_equals(results(json.loads((out / "summary.json").read_text())), expected, kill)
        record = json.loads((out / resume.RECORD).read_text())
        assert len(record["resumed"]) == 1
        assert not list(tmp_path.glob(f".{out.name}.staging-*"))
        assert not any((out / name).exists() for name in resume.RESTART_FILES)
    # the kill points were where they were meant to be
    assert record["resumed"][0]["checkpoints"] == ["drive-step-0001.h5", "drive-step-0002.h5", "equilibrate.h5"]


@pytest.mark.mpi
@pytest.mark.slow
def test_fe_killed_under_two_ranks_resumes_under_two_ranks(tmp_path):
    """Two ranks repeat themselves only to round-off (the parallel LU and reductions): two
    uninterrupted runs differ by ~1e-13 relative, so the resumed run is compared to that."""
    whole = multiscale("run", "coarse", "--out", str(tmp_path / "whole"), ranks=2)
    assert whole.returncode == 0, whole.stderr[-2000:]
    killed = multiscale("run", "coarse", "--out", str(tmp_path / "out"), kill="fe_step:1", ranks=2)
    assert killed.returncode != 0 and not (tmp_path / "out").exists()
    assert multiscale("run", "--resume", str(tmp_path / "out")).returncode == 2  # not with 1 rank
    resumed = multiscale("run", "--resume", str(tmp_path / "out"), ranks=2)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    record = json.loads((tmp_path / "out" / resume.RECORD).read_text())
    assert record["resumed"][0]["fe_steps_done"] == 1
    a = flat(results(json.loads((tmp_path / "whole" / "summary.json").read_text())))
    b = flat(results(json.loads((tmp_path / "out" / "summary.json").read_text())))
    assert a.keys() == b.keys()
    for key, value in a.items():
        if isinstance(value, float):
            assert b[key] == pytest.approx(value, rel=1e-9, abs=1e-15), key
        else:
            assert b[key] == value, key


def fake_stage(tmp_path, name="out", pid="999999999", **record):
    stage = tmp_path / f".{name}.staging-{pid}"
    stage.mkdir()
    values = {"scene": {}, "code": resume.code_fingerprint(), "ranks": 1,
              "numba_threads": resume.numba.config.NUMBA_NUM_THREADS, "overwrite": False, "resumed": []}
    values.update(record)
    (stage / resume.RECORD).write_text(json.dumps(values))
    return stage


def test_resume_without_a_killed_run_is_exit_2(tmp_path, capsys):
    assert cli.main(["run", "--resume", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no staging folder of a killed run" in err[0]
    fake_stage(tmp_path, pid=str(os.getpid()))  # a living process: its run goes on
    assert cli.main(["run", "--resume", str(tmp_path / "out")]) == 2


def test_resume_refuses_other_code_or_ranks(tmp_path, capsys):
    stage = fake_stage(tmp_path, code="0" * 64)
    assert cli.main(["run", "--resume", str(tmp_path / "out")]) == 2
    assert "the code changed" in capsys.readouterr().err
    assert stage.is_dir()  # left as it was
    stage.rename(tmp_path / "gone")
    fake_stage(tmp_path, ranks=2)
    assert cli.main(["run", "--resume", str(tmp_path / "out")]) == 2
    assert "ranks = 2" in capsys.readouterr().err


def test_resume_takes_no_scene(tmp_path, capsys):
    assert cli.main(["run", "coarse", "--resume", str(tmp_path / "out")]) == 2
    assert "--resume: takes no SCENE" in capsys.readouterr().err


def flip_byte(path, dataset):
    """Flip one byte inside the first chunk of ``dataset`` of the HDF5 file ``path``."""
    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    data[info.byte_offset + info.size // 2] ^= 0x5A
    path.write_bytes(bytes(data))


def test_damaged_fe_history_is_an_input_error(tmp_path, coarse_exact_history):
    path = tmp_path / "fe_history.h5"
    coupling.write_fe_history(path, coarse_exact_history)
    coupling.read_fe_history(path)
    flip_byte(path, "/steps/displacement")
    with pytest.raises(coupling.CouplingError, match=r"fe_history\.h5: dataset /steps/displacement .*damaged"):
        coupling.read_fe_history(path)


def tissue():
    points = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.021, 0], [0.0, 0.0, 0.02]], float)
    return ab_models.make_tissue(points, np.full(4, 0.01), cutoff=1.5)


def test_damaged_agents_h5_is_an_input_error(tmp_path):
    path = tmp_path / "agents.h5"
    ab_models.save_tissue(path, tissue())
    ab_models.load_tissue(path)
    flip_byte(path, "/tissue/positions")
    with pytest.raises(ab_models.ABInputError, match="agents.h5 is damaged"):
        ab_models.load_tissue(path)


def test_damaged_checkpoint_is_an_input_error(tmp_path):
    t = tissue()
    field = ab_models.ForceField([0.05, 0, 0, 0, 0, 180.0])
    nlist = ab_models.NeighbourList(t)
    path = tmp_path / "state.h5"
    ab_models.save_state(path, t, field, nlist, attrs={"step": 3})
    assert ab_models.load_state(path, t, field, nlist) == {"step": 3}
    flip_byte(path, "nlist_nbr")
    with pytest.raises(ab_models.ABInputError, match="state.h5 is damaged"):
        ab_models.load_state(path, t, field, nlist)
