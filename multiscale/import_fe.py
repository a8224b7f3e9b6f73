"""`multiscale import-fe`: an FE displacement history made elsewhere -> fe_history.h5.

The conversion is `coupling.import_fe` (which files, which fields, how radii, ends and the
reference step are derived); this module parses the command's values and writes the file
atomically. A scene then drives the agents from it with ``coupling.fe_history = "PATH"``.
"""
from __future__ import annotations

from pathlib import Path

import coupling
from coupling.import_fe import import_fe

from .atomic import atomic_path
from .errors import OutputError, SceneError


def parse_pressures(text: str | None) -> list[float] | None:
    """'0,6.666,13.332' -> [0.0, 6.666, 13.332] (kPa); None stays None."""
    if text is None:
        return None
    try:
        return [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise SceneError(f"--pressure-kpa {text!r}: expected comma-separated numbers (kPa), one per step") from None


def convert(sources: list[Path], out: Path, *, pressure_kpa: str | None = None, times_are_kpa: bool = False,
            ends: str | None = None, displacement_name: str = "displacement", stress_name: str = "stress",
            overwrite: bool = False) -> str:
    """Convert ``sources`` into the FE history file ``out``; returns a one-paragraph account
    (steps, pressures, radii, ends, whether cell stress was found)."""
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"--out {out} is a folder; give the FE history file to write (e.g. {out / 'fe_history.h5'})")
    if out.exists() and not overwrite:
        raise OutputError(f"--out {out} already exists; choose another file or pass --overwrite")
    history = import_fe(sources, parse_pressures(pressure_kpa), times_are_kpa, ends,
                        displacement_name, stress_name)
    try:
        with atomic_path(out) as tmp:
            coupling.write_fe_history(tmp, history)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot be written ({exc.strerror or exc})") from None
    kpa = ", ".join(f"{p * 1e3:.6g}" for p in history.pressure_mpa)
    return (f"wrote {out}: {history.nodes.shape[0]} nodes, {history.cells.shape[0]} hexahedra, "
            f"{history.n_steps} steps (reference included) at {kpa} kPa, ends {history.attrs['ends']}, "
            f"sector {history.attrs['sector']}, final radii {history.inner_radius_mm[-1]:.6f} / "
            f"{history.outer_radius_mm[-1]:.6f} mm, "
            f"{'cell stress' if history.has_stress else 'no cell stress (radii only)'}")
