"""What produced a run: summary.json["provenance"], the footer line of table.md and the
report, and the fully resolved scene ``scene.resolved.toml``.

``summary["provenance"]`` holds: ``code`` (package version; git commit and dirty flag when
the package runs from a git checkout, else ``git`` null), ``versions`` (Python, dolfinx,
PETSc, numba, numpy, scipy, h5py, meshio, pyvista, mpi4py; null when not installed),
``mpi_ranks``, ``threads`` (NUMBA_NUM_THREADS as numba uses it, the OMP_NUM_THREADS and
OPENBLAS_NUM_THREADS environment values), ``host`` and ``platform``, ``started_utc`` /
``ended_utc`` (ISO 8601), ``command`` (argv), ``seeds``, ``wall_s`` (stage wall times in
seconds, from the summary's blocks), ``peak_rss_mib`` (rank 0's peak resident memory) and
``scene`` (every key with its default filled in). ``scene.resolved.toml`` is that scene as a
scene file: ``multiscale run scene.resolved.toml`` runs the same model.
"""
from __future__ import annotations

import datetime
import importlib
import importlib.metadata
import json
import os
import platform
import resource
import socket
import subprocess
import sys
from pathlib import Path

import numba
import tomli_w
from petsc4py import PETSc

from . import __version__
from .atomic import write_text
from .errors import OutputError

RESOLVED_SCENE = "scene.resolved.toml"
#: package -> (module to ask for __version__ when its metadata is absent)
_VERSIONED = {"dolfinx": "dolfinx", "numba": "numba", "numpy": "numpy", "scipy": "scipy",
              "h5py": "h5py", "meshio": "meshio", "pyvista": "pyvista", "mpi4py": "mpi4py"}


def utc_now(seconds_ago: float = 0.0) -> str:
    """The time ``seconds_ago`` s before now, UTC, ISO 8601 to the second
    (``2026-01-31T12:00:00Z``)."""
    t = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(seconds=seconds_ago)
    return t.strftime("%Y-%m-%dT%H:%M:%SZ")


def code_version() -> dict:
    """{"package": version, "git": commit hash or None, "dirty": bool or None}: the commit
    and whether tracked files differ from it when the package lives in a git checkout."""
    root = Path(__file__).resolve().parent.parent
    out = {"package": __version__, "git": None, "dirty": None}
    if not (root / ".git").exists():
        return out
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=20, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=20, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return out
    out.update(git=commit, dirty=bool(status.strip()))
    return out


def _module_version(name: str) -> str | None:
    module = sys.modules.get(name)
    if module is None:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
        try:
            module = importlib.import_module(name)
        except ImportError:
            return None
    return str(getattr(module, "__version__", None) or "unknown")


def library_versions() -> dict:
    """Versions of Python and of the libraries a run uses ({name: version or None})."""
    versions = {"python": platform.python_version()}
    versions.update({name: _module_version(module) for name, module in _VERSIONED.items()})
    versions["petsc"] = ".".join(str(v) for v in PETSc.Sys.getVersion())
    return versions


def stage_wall_times(summary: dict) -> dict:
    """The stage wall times (s) the summary's blocks hold, under one name each."""
    fe, ab = summary.get("fe", {}), summary.get("ab", {})
    found = {"fe": fe.get("wall_s"), "fe_solve": fe.get("solve_s"), "seeding": ab.get("seed_wall_s"),
             "agents": ab.get("wall_s"), "analysis": summary.get("analysis_wall_s"),
             "total": summary.get("wall_s")}
    return {k: v for k, v in found.items() if v is not None}


def resolved_scene(scene: dict) -> dict:
    """The scene with every key (defaults filled in), without the loader's bookkeeping."""
    return {k: v for k, v in scene.items() if not k.startswith("_")}


def provenance(summary: dict, scene: dict, started_utc: str, mpi_ranks: int, argv=None) -> dict:
    """summary.json["provenance"] for a finished run (module docstring); ``summary`` holds the
    blocks with their wall times."""
    return {
        "code": code_version(), "versions": library_versions(), "mpi_ranks": int(mpi_ranks),
        "threads": {"numba": int(numba.config.NUMBA_NUM_THREADS),
                    "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
                    "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
        "host": socket.gethostname(), "platform": platform.platform(),
        "started_utc": started_utc, "ended_utc": utc_now(),
        "command": list(sys.argv if argv is None else argv),
        "seeds": {"agents.seed": scene["agents"]["seed"]},
        "wall_s": stage_wall_times(summary),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "scene": resolved_scene(scene),
    }


def write_resolved_scene(path: Path, scene: dict) -> None:
    """``scene.resolved.toml``: every key of the scene, loadable by ``load_scene``."""
    write_text(path, "# Every key of the scene this run used (defaults filled in).\n"
               + tomli_w.dumps(resolved_scene(scene)))


def provenance_footer(summary: dict) -> str:
    """One Markdown line naming what produced the run (for table.md and the report);
    empty when the summary has no provenance."""
    p = summary.get("provenance")
    if not p:
        return ""
    code, v = p["code"], p["versions"]
    commit = f"git {code['git'][:12]}{' (dirty)' if code['dirty'] else ''}" if code["git"] else "not a git checkout"
    libs = ", ".join(f"{name} {v[name]}" for name in ("python", "dolfinx", "petsc", "numba", "numpy") if v.get(name))
    return (f"_Provenance: multiscale-artery {code['package']}, {commit}; {libs}; {p['mpi_ranks']} MPI rank(s), "
            f"{p['threads']['numba']} Numba thread(s); host {p['host']}; {p['started_utc']} to {p['ended_utc']}; "
            f"{p['wall_s'].get('total', float('nan')):.1f} s, peak {p['peak_rss_mib']:.0f} MiB._")


def read_run_summary(out: Path) -> dict:
    """summary.json of the run folder ``out``; OutputError when ``out`` is not one."""
    out = Path(out)
    path = out / "summary.json"
    if not path.is_file():
        raise OutputError(f"{out}: not a run folder (no summary.json)")
    try:
        summary = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OutputError(f"{path}: cannot be read as JSON ({exc})") from None
    if not isinstance(summary, dict):
        raise OutputError(f"{path}: not a run summary (a JSON object is expected)")
    return summary


def provenance_lines(summary: dict) -> list[str]:
    """The provenance block of a summary as indented text lines (``multiscale inspect``)."""
    p = summary.get("provenance")
    if not p:
        return ["provenance: none recorded (a run of an earlier version)"]
    code, v = p["code"], p["versions"]
    git = f"{code['git']}{' (dirty)' if code['dirty'] else ''}" if code["git"] else "not a git checkout"
    walls = ", ".join(f"{k} {t:.1f} s" for k, t in p["wall_s"].items())
    return ["provenance:",
            f"  code: multiscale-artery {code['package']}, {git}",
            "  versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val),
            f"  MPI ranks {p['mpi_ranks']}, threads {json.dumps(p['threads'])}",
            f"  host {p['host']} ({p['platform']})",
            f"  started {p['started_utc']}, ended {p['ended_utc']}",
            "  command: " + " ".join(p["command"]),
            f"  seeds: {json.dumps(p['seeds'])}",
            f"  wall times: {walls}; peak memory {p['peak_rss_mib']:.0f} MiB"]
