"""Atomic file writes: a temporary name in the same folder, then `os.replace`.

An interrupted run never leaves a half-written file under a final name. This is the
project's one atomic-write helper: `atomic_path` wraps any library writer
(``with atomic_path(p) as tmp: ab_models.save_tissue(tmp, tissue)``), the other functions
are the common cases.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the non-interactive backend)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path next to `path`, with the same suffix (writers that pick their
    format by the suffix, as VTK and meshio do, see the right one); when the block ends
    without an exception, the temporary file replaces `path` (made with the ordinary
    permissions of a new file). On an exception it is removed and `path` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a result file is as any other
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | os.PathLike, text: str, fsync: bool = False) -> None:
    """Write `text` to `path` atomically; with `fsync` the data reach the disk before the
    rename (for files a later run resumes from)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w") as fh:
            fh.write(text)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())


def json_safe(data):
    """`data` with every NaN or infinite float replaced by None (JSON has no NaN)."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: json_safe(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [json_safe(v) for v in data]
    return data


def write_json(path: str | os.PathLike, data, fsync: bool = False) -> None:
    """Write `data` as indented JSON (a trailing newline) to `path` atomically; NaN and
    infinities are written as null, so that strict JSON readers accept every file."""
    text = json.dumps(json_safe(data), indent=2, sort_keys=False, allow_nan=False)
    write_text(path, text + "\n", fsync=fsync)


def write_json_and_markdown(folder: str | os.PathLike, stem: str, data, markdown: str) -> None:
    """An experiment's results: FOLDER/STEM.json (``data``) and FOLDER/STEM.md, each atomic."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / f"{stem}.json", data)
    write_text(folder / f"{stem}.md", markdown)


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> None:
    """Save a matplotlib figure as PNG atomically, then close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
