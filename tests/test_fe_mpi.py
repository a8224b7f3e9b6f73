"""The FE run under ``mpirun -n 2`` equals the serial run (radii and gathered history)."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from fe_models.history import read_history  # noqa: E402

SCRIPT = """
import json, sys
from fe_models.run import run_pressurization
from multiscale.fe_settings import fe_settings
from multiscale.scene import load_scene
settings = fe_settings(load_scene(None, json.loads(sys.argv[1])))
res = run_pressurization(settings, sys.argv[2], progress=False)
from mpi4py import MPI
if MPI.COMM_WORLD.rank == 0:
    print("RESULT " + json.dumps(res["fe"]))
"""


def mpirun_command(n):
    exe = shutil.which("mpirun") or shutil.which("mpiexec")
    if exe is None:
        pytest.skip("mpirun not found")
    cmd = [exe]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-run-as-root")
    return cmd + ["--oversubscribe", "-n", str(n)]


def run_case(tmp_path, name, overrides, ranks):
    out = tmp_path / name
    cmd = [sys.executable, "-c", SCRIPT, json.dumps(overrides), str(out)]
    if ranks > 1:
        cmd = mpirun_command(ranks) + cmd
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert len(line) == 1, proc.stdout[-2000:]
    return json.loads(line[0][7:]), read_history(out / "fe_history.h5")


@pytest.mark.mpi
@pytest.mark.slow
@pytest.mark.parametrize("ends", ["fixed", "free"])
def test_two_ranks_equal_one(tmp_path, ends):
    overrides = ["mesh.n_radial=2", "mesh.n_circumferential=16", "mesh.n_axial=6",
                 "material.coefficients_mpa=[0.0357, 0.01]", "loading.load_steps=2",
                 f"loading.ends='{ends}'", "output.items=['fe_history', 'fe_xdmf']"]
    serial, h1 = run_case(tmp_path, "serial", overrides, 1)
    parallel, h2 = run_case(tmp_path, "mpi", overrides, 2)
    assert parallel["ranks"] == 2 and serial["ranks"] == 1
    for key in ("inner_radius_mm", "outer_radius_mm", "axial_stretch"):
        assert abs(parallel[key] / serial[key] - 1) <= 1e-8, key
    assert np.array_equal(h1["mesh/nodes"], h2["mesh/nodes"])
    assert np.array_equal(h1["mesh/cells"], h2["mesh/cells"])
    np.testing.assert_array_equal(h1["steps/load"], h2["steps/load"])
    u1, u2 = h1["steps/displacement"], h2["steps/displacement"]
    assert u1.shape == u2.shape
    np.testing.assert_allclose(u2, u1, rtol=0, atol=1e-8 * np.abs(u1).max())
    s1, s2 = h1["cells/stress"], h2["cells/stress"]
    np.testing.assert_allclose(s2, s1, rtol=0, atol=1e-7 * np.abs(s1).max())
    np.testing.assert_allclose(h2["steps/inner_radius_mm"], h1["steps/inner_radius_mm"],
                               rtol=1e-8)
    assert (tmp_path / "mpi" / "fe.xdmf").is_file()
