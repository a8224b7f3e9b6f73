"""The same scene under `mpirun -n 2` writes the same summary as one process."""
import json
import math
import os
import shutil
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.mpi, pytest.mark.slow]


def _numbers(tree, prefix=""):
    """Flatten the numeric leaves of a summary, leaving out what measures cost rather than
    result: wall times (the provenance's per-stage ones too), timings, rank and thread counts,
    peak memory and the FE linear solver's counters (which depend on the partition)."""
    out = {}
    if isinstance(tree, dict):
        for k, v in tree.items():
            out.update(_numbers(v, f"{prefix}.{k}"))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out.update(_numbers(v, f"{prefix}[{i}]"))
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        parts = prefix.split(".")
        cost = (parts[-1].endswith("_s") or "timings" in parts or "ranks" in parts or "peak_rss_mib" in parts
                or any(w in prefix for w in ("krylov", "linear", "factoriz", "s_per_newton"))
                or any(w in parts for w in ("wall_s", "render_s", "mpi_ranks", "threads")))
        if not cost:
            out[prefix] = float(tree)
    return out


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="mpirun not installed")
def test_two_ranks_give_the_serial_summary(tmp_path):
    args = ["-m", "multiscale", "run", "coarse", "--no-progress"]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    serial = subprocess.run([sys.executable, *args, "--out", str(tmp_path / "serial")],
                            capture_output=True, text=True, timeout=900, env=env)
    assert serial.returncode == 0, serial.stderr[-2000:]
    mpi = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
                          *args, "--out", str(tmp_path / "mpi")],
                         capture_output=True, text=True, timeout=900, env=env)
    assert mpi.returncode == 0, mpi.stderr[-2000:]
    a = _numbers(json.loads((tmp_path / "serial" / "summary.json").read_text()))
    b = _numbers(json.loads((tmp_path / "mpi" / "summary.json").read_text()))
    assert a.keys() == b.keys()
    worst = max((abs(a[k] - b[k]) / max(abs(a[k]), 1e-12), k) for k in a if math.isfinite(a[k]))
    assert worst[0] <= 1e-6, worst


MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2"]


def _mpirun(args, timeout=300):
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    res = subprocess.run([*MPIRUN, sys.executable, *args], capture_output=True, text=True,
                         timeout=timeout, env=env)
    ours = [line for line in res.stderr.splitlines() if line.startswith("multiscale")]
    return res.returncode, ours


def _read_only_out(tmp_path):
    if os.geteuid() == 0:
        return "/sys/multiscale-mpi-out"  # not writable even for root
    (tmp_path / "ro").mkdir(mode=0o555)
    return str(tmp_path / "ro" / "out")


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="mpirun not installed")
def test_read_only_out_ends_every_rank_with_one_line(tmp_path):
    code, lines = _mpirun(["-m", "multiscale", "run", "coarse", "--no-progress", "--out", _read_only_out(tmp_path)])
    assert code == 2 and len(lines) == 1 and "not writable" in lines[0], lines


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="mpirun not installed")
def test_bad_scene_ends_every_rank_with_one_line(tmp_path):
    code, lines = _mpirun(["-m", "multiscale", "run", "coarse", "--set", "loading.presure_kpa=1",
                           "--out", str(tmp_path / "o")])
    assert code == 2 and len(lines) == 1 and "unknown scene key loading.presure_kpa" in lines[0], lines
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="mpirun not installed")
def test_an_error_on_one_rank_alone_aborts_the_job_with_its_status(tmp_path):
    """Rank 1 fails while rank 0 waits in a collective: no hang, the job ends with status 2."""
    script = tmp_path / "one_rank.py"
    script.write_text(
        "from mpi4py import MPI\n"
        "from multiscale import errors\n"
        "comm = MPI.COMM_WORLD\n"
        "errors.prepare_agreement(comm)\n"
        "errors.AGREEMENT_TIMEOUT_S = 2.0\n"
        "def action():\n"
        "    if comm.rank == 1:\n"
        "        raise errors.SceneError('only rank 1 fails')\n"
        "    comm.barrier()\n"
        "    return 0\n"
        "raise SystemExit(errors.reporting_errors('multiscale', action, comm))\n")
    code, lines = _mpirun([str(script)], timeout=120)
    assert code == 2 and lines == ["multiscale: error: only rank 1 fails"]
