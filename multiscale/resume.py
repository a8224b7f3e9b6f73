"""Restart of a killed run: ``multiscale run --resume OUT``.

A run staged by ``pipeline.run_staged`` is restartable. Its staging folder
``.OUT.staging-PID`` beside OUT holds, while the run goes on::

    resume.json        what the run is: scene (resolved), code fingerprint, MPI ranks,
                       Numba threads, --overwrite; and the list of resumes so far
    fe_steps/          step-KKKK.rank-R.h5: each completed FE load step (fe_models.history)
    fe_result.json     the FE summary blocks, once the FE stage is complete
    fe_history.h5      the FE history (the FE stage's output)
    checkpoints/       drive-step-KKKK.h5 after each load step of the drive,
                       equilibrate.h5 every coupling.checkpoint_every iterations of the
                       final equilibration (coupling.drive_tissue)
    step_radii.json    the FE and AB surface radii of every load step driven so far
    ...                the result files as they are written

``--resume OUT`` takes over the staging folder of OUT whose process is gone (renamed to
the new process's id), checks that the code, the number of MPI ranks and of Numba threads
are those of the killed run, and runs the stored scene again: the FE stage continues after
its last saved load step (or is skipped when complete), seeding, relaxation and bonding are
recomputed (deterministic, and cheaper than storing them), and the drive continues from
its latest checkpoint. The model is deterministic (on Debian 12; Debian 13's PETSc/MUMPS
sometimes repeat an FE ramp only to ~1e-13, docs/fe_models.md): the summary equals the uninterrupted
run's in every value but the times. The restart files are removed before the folder is
swapped in as OUT; resume.json stays as the run's record.

For tests, ``MULTISCALE_KILL_AT=NAME[:N]`` kills the process (SIGKILL) the N-th time (default
first) it reaches the point NAME of ``KILL_POINTS``.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
from pathlib import Path

import numba

from . import outdir
from .atomic import write_json
from .errors import OutputError

RECORD = outdir.RESUME_RECORD
FE_RESULT = "fe_result.json"
CHECKPOINTS = "checkpoints"
#: what a finished run no longer needs (removed before the swap)
#: the per-step radii recorded so far (`multiscale.measures.StepRecorder`)
STEP_RECORD = "step_radii.json"
RESTART_FILES = ("fe_steps", CHECKPOINTS, FE_RESULT, STEP_RECORD)
KILL_ENV = "MULTISCALE_KILL_AT"
#: the named points of ``kill_point``: after an FE load step is saved, after the FE stage,
#: after a drive checkpoint, after an equilibration checkpoint, before the result files
KILL_POINTS = ("fe_step", "fe_done", "drive_step", "equilibrate", "write")
_PACKAGES = ("ab_models", "coupling", "fe_models", "multiscale")
_reached: dict = {}


def code_fingerprint() -> str:
    """sha256 of the Python sources (and shipped data) of the model's packages."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.is_file() and path.suffix in (".py", ".json", ".toml"):
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()


def write_record(stage: Path, scene: dict, ranks: int, overwrite: bool) -> None:
    """resume.json of a new run (rank 0)."""
    write_json(stage / RECORD, {"scene": scene, "code": code_fingerprint(), "ranks": ranks,
                                "numba_threads": numba.config.NUMBA_NUM_THREADS,
                                "overwrite": overwrite, "resumed": []})


def find_stage(out: Path) -> Path:
    """The staging folder of OUT left by a killed run (its process gone, its resume.json
    present); the newest if several. OutputError if there is none."""
    prefix = f".{out.name}.staging-"
    candidates = [p for p in out.parent.glob(prefix + "*")
                  if p.is_dir() and (p / RECORD).is_file() and not outdir.process_alive(p.name[len(prefix):])]
    if not candidates:
        raise OutputError(f"--resume {out}: no staging folder of a killed run beside it "
                          f"({out.parent / (prefix + 'PID')} with {RECORD}); start the run again")
    return max(candidates, key=lambda p: p.stat().st_mtime)


def take_over(stage: Path, out: Path, token: str, ranks: int) -> tuple[dict, bool, Path]:
    """Check the killed run's record against this process and rename its staging folder to
    this run's token; returns (scene, overwrite, new staging path). OutputError if the code,
    MPI ranks or Numba threads differ."""
    try:
        record = json.loads((stage / RECORD).read_text())
        scene, code = record["scene"], record["code"]
    except (OSError, ValueError, KeyError) as exc:
        raise OutputError(f"{stage / RECORD}: unreadable ({exc}); start the run again") from None
    if code != code_fingerprint():
        raise OutputError(f"--resume {out}: the code changed since the run was started "
                          f"({stage.name}); a resumed run must use the same code; start it again")
    for key, now in (("ranks", ranks), ("numba_threads", numba.config.NUMBA_NUM_THREADS)):
        if record.get(key) != now:
            raise OutputError(f"--resume {out}: the run used {key} = {record.get(key)}, this one "
                              f"{now}; resume it with the same {key}")
    new = stage.with_name(f".{out.name}.staging-{token}")
    os.replace(stage, new)
    record["resumed"].append({"from": stage.name, "fe_steps_done": len(list((new / "fe_steps").glob("step-*.rank-0.h5"))),
                              "checkpoints": sorted(p.name for p in (new / CHECKPOINTS).glob("*.h5"))})
    write_json(new / RECORD, record)
    return scene, bool(record.get("overwrite")), new


def remove_restart_files(stage: Path) -> None:
    """Drop what only a restart needs (``RESTART_FILES``) from a finished staging folder."""
    for name in RESTART_FILES:
        path = stage / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def kill_point(name: str) -> None:
    """Test hook: SIGKILL this process at the N-th arrival at point ``name`` when
    MULTISCALE_KILL_AT is NAME[:N] (module docstring)."""
    wanted = os.environ.get(KILL_ENV)
    if not wanted:
        return
    point, _, count = wanted.partition(":")
    if point != name:
        return
    _reached[name] = _reached.get(name, 0) + 1
    if _reached[name] == int(count or 1):
        os.kill(os.getpid(), signal.SIGKILL)
