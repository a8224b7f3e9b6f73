"""The output folder of a run: staged, then swapped in whole.

A run writes into a staging folder beside OUT. Only when every file is complete is the
staging folder renamed onto OUT (an earlier OUT is moved aside first and removed after the
swap). A run that fails or is killed leaves OUT exactly as it was.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from .errors import OutputError

MARKERS = ("summary.json", "fe_history.h5")


def check_target(out: Path, overwrite: bool) -> None:
    """Refuse an OUT that holds an earlier run unless `overwrite`."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise OutputError(f"--out {out} already holds files (an earlier run?); choose another "
                          "folder or pass --overwrite")


def staging_path(out: Path, token: str) -> Path:
    return out.parent / f".{out.name}.staging-{token}"


def make_staging(out: Path, token: str) -> Path:
    stage = staging_path(out, token)
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    return stage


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
