"""The output folder of a run: staged, then swapped in whole.

A run writes into a staging folder `.NAME.staging-TOKEN` beside OUT (TOKEN: the process id
of rank 0). Only when every file is complete is the staging folder renamed onto OUT (an
earlier OUT is moved aside to `.NAME.old-PID` first and removed after the swap). A run that
fails or is killed leaves OUT exactly as it was.

Every run output holds the marker file RUN_MARKER; `--overwrite` replaces only a folder
that is a run output (`MARKERS`) or empty, never any other folder. Staging and set-aside folders of
processes that no longer run (killed runs) are removed by the next run into the same parent
folder (`remove_stale`), except killed runs that `multiscale run --resume` can continue.
"""
from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from .errors import OutputError

#: the file every run output holds: `--overwrite` replaces only folders that have it
RUN_MARKER = ".multiscale-run"
#: files that mark a folder as a run's output: RUN_MARKER, or in the output of a run made
#: before the marker existed, a summary.json of a run (with "scene" and "fe")
MARKERS = (RUN_MARKER, "summary.json")
#: the restart record of a staging folder (`multiscale.resume.RECORD`)
RESUME_RECORD = "resume.json"
_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?:staging|old)-(?P<pid>\d+)$")


def is_run_output(folder: Path) -> bool:
    """True when `folder` is a previous run's output (`MARKERS`)."""
    folder = Path(folder)
    if (folder / RUN_MARKER).is_file():
        return True
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(summary, dict) and {"scene", "fe"} <= set(summary)


def check_target(out: Path, overwrite: bool) -> None:
    """Refuse an OUT that holds files unless `overwrite` and OUT is a run output."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} exists and is not a folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise OutputError(f"--out {out} already holds files (an earlier run?); choose another "
                          "folder or pass --overwrite")
    if not is_run_output(out):
        raise OutputError(f"--out {out} holds files but is not the output of a multiscale run "
                          f"(no {RUN_MARKER} file, no run summary.json): --overwrite replaces only run outputs; "
                          "choose another folder")


def staging_path(out: Path, token: str) -> Path:
    return out.parent / f".{out.name}.staging-{token}"


def make_staging(out: Path, token: str) -> Path:
    stage = staging_path(out, token)
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    (stage / RUN_MARKER).write_text("output of `multiscale run`: --overwrite may replace this folder\n")
    return stage


def process_alive(pid: int | str) -> bool:
    """True while the process `pid` runs (a token that is no process id: False)."""
    try:
        os.kill(int(pid), 0)
    except (ValueError, ProcessLookupError):
        return False
    except PermissionError:
        return True
    return True


def run_name(leftover: Path) -> str:
    """NAME of a leftover folder `.NAME.staging-PID` or `.NAME.old-PID`."""
    match = _LEFTOVER.match(leftover.name)
    return match["name"] if match else leftover.name


def remove_stale(out: Path) -> list[tuple[Path, bool]]:
    """Clear the leftovers of dead processes beside OUT before a new run into OUT: staging
    (`.NAME.staging-PID`) and set-aside (`.NAME.old-PID`) folders whose process PID no
    longer runs. A staging folder holding RESUME_RECORD of another NAME is a killed run that
    `multiscale run --resume` can continue: it is kept; every other leftover is removed
    (the new run into OUT supersedes OUT's own killed run). Returns [(folder, kept)]."""
    parent, done = out.parent, []
    if not parent.is_dir():
        return done
    for path in sorted(parent.iterdir()):
        match = _LEFTOVER.match(path.name)
        if match is None or not path.is_dir() or process_alive(match["pid"]):
            continue
        if ".old-" in path.name and not (parent / match["name"]).exists():
            continue  # killed between the two renames of `commit`: this is the only copy
        if ".staging-" in path.name and match["name"] != out.name and (path / RESUME_RECORD).is_file():
            done.append((path, True))
            continue
        shutil.rmtree(path, ignore_errors=True)
        done.append((path, False))
    return done


def commit(stage: Path, out: Path) -> None:
    """Swap the finished staging folder in as OUT."""
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(stage, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def discard(stage: Path) -> None:
    shutil.rmtree(stage, ignore_errors=True)
