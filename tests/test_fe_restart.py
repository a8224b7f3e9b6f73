"""A restartable FE ramp (``run_pressurization(restartable=True)``): stopped after a load
step and started again on the same folder, it repeats the uninterrupted ramp bit for bit;
its files carry checksums that the readers verify."""

import h5py
import numpy as np
import pytest

pytest.importorskip("dolfinx")

from petsc4py import PETSc  # noqa: E402

from fe_models import FEInputError  # noqa: E402
from fe_models.history import STEPS_DIR, read_history, step_path  # noqa: E402
from fe_models.run import run_pressurization  # noqa: E402
from multiscale.fe_settings import fe_settings  # noqa: E402
from multiscale.scene import load_scene  # noqa: E402

TIMING_KEYS = ("wall_s", "solve_s", "s_per_newton_iteration", "timings")
#: whether an FE ramp repeats itself bit for bit here: with Debian 12's PETSc 3.18 / MUMPS 5.5
#: it does; with Debian 13's PETSc 3.22 / MUMPS 5.7 two uninterrupted lagged_lu ramps in one
#: process sometimes differ (~4e-13 in the radii, one Newton iteration), so a restart there
#: is compared to 1e-9 (as under MPI)
FE_REPRODUCIBLE = PETSc.Sys.getVersion() < (3, 20, 0)


class Stop(Exception):
    pass


def settings(linear="lagged_lu", steps=4):
    return fe_settings(load_scene("coarse", [f"loading.load_steps={steps}", f'solver.linear="{linear}"',
                                             "mesh.n_axial=2"]))


def stop_after(step):
    def on_step(k):
        if k == step:
            raise Stop
    return on_step


def without_timings(fe):
    out = {k: v for k, v in fe.items() if k not in TIMING_KEYS}
    out["timings"] = {k: v for k, v in fe["timings"].items() if not k.endswith("_s")}
    return out


@pytest.mark.parametrize("linear", ["lagged_lu", "mumps"])
@pytest.mark.parametrize("stop", [1, 3])
def test_restarted_ramp_repeats_the_uninterrupted_one(tmp_path, linear, stop):
    s = settings(linear)
    whole = run_pressurization(s, tmp_path / "whole", progress=False)
    with pytest.raises(Stop):
        run_pressurization(s, tmp_path / "cut", progress=False, restartable=True, on_step=stop_after(stop))
    assert not (tmp_path / "cut" / "fe_history.h5").exists()
    seen = []
    cut = run_pressurization(s, tmp_path / "cut", progress=False, restartable=True, on_step=seen.append)
    assert seen == list(range(stop + 1, 5))
    a, b = read_history(tmp_path / "whole" / "fe_history.h5"), read_history(tmp_path / "cut" / "fe_history.h5")
    if not FE_REPRODUCIBLE:
        for key in a:
            if key != "attrs":
                assert np.allclose(a[key], b[key], rtol=1e-9, atol=1e-12), key
        return
    assert without_timings(cut["fe"]) == without_timings(whole["fe"])
    for key in a:
        if key != "attrs":
            assert np.array_equal(a[key], b[key]), key


def test_damaged_step_file_is_an_input_error(tmp_path):
    s = settings("mumps", steps=2)
    with pytest.raises(Stop):
        run_pressurization(s, tmp_path, progress=False, restartable=True, on_step=stop_after(1))
    path = step_path(tmp_path / STEPS_DIR, 1, 0)
    with h5py.File(path, "r") as h:
        offset = h["u_local"].id.get_offset()
        if offset is None:  # chunked: the first chunk's address
            offset = h["u_local"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 8] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(FEInputError, match="step-0001.rank-0.h5"):
        run_pressurization(s, tmp_path, progress=False, restartable=True)
