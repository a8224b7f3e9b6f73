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
    result: wall times, timings, rank counts, peak memory and the FE linear solver's
    counters (which depend on the partition)."""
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
                or any(w in prefix for w in ("krylov", "linear", "factoriz", "s_per_newton")))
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
