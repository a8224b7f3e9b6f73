"""The agents' bond law of a scene: c_1..c_6 and the volume modulus, from a calibration file
(``agents.calibration``) or from the scene's own ``agents.coefficients_mpa`` and
``agents.volume_modulus_mpa``, with the checks that the calibration fits the scene's bond
mode."""
from __future__ import annotations

import json
import math
from pathlib import Path

import ab_models
import numpy as np

from .errors import SceneError


def bond_calibration_path(name_or_path: str) -> Path:
    """A shipped agent calibration (ab_models/data/NAME.json) or a path to one."""
    path = Path(name_or_path)
    if path.suffix != ".json" and not path.exists():
        path = Path(ab_models.__file__).resolve().parent / "data" / f"{name_or_path}.json"
    return path


def bond_coefficients(scene: dict) -> np.ndarray:
    """The bond c_1..c_6 (MPa) of the scene: from its calibration file or its coefficients."""
    return bond_parameters(scene)[0]


def bond_parameters(scene: dict) -> tuple[np.ndarray, float]:
    """(c_1..c_6 (6,) in MPa, volume modulus K in MPa) of the scene: both from its calibration
    file (fitted together; K = 0 in a calibration without one), or coefficients_mpa and
    volume_modulus_mpa when agents.calibration is empty. Raises SceneError for a calibration
    that cannot be read or was fitted for another bond mode."""
    a = scene["agents"]
    if not a["calibration"]:
        return np.asarray(a["coefficients_mpa"], dtype=float), float(a["volume_modulus_mpa"])
    path = bond_calibration_path(a["calibration"])
    try:
        data = json.loads(path.read_text())
        coeffs = np.asarray(data["coefficients_mpa"], dtype=float)
    except (OSError, ValueError, KeyError) as exc:
        raise SceneError(f"agents.calibration {path}: cannot read coefficients_mpa ({exc})") from None
    if coeffs.shape != (6,) or not np.all(np.isfinite(coeffs)) or np.any(coeffs < 0):
        raise SceneError(f"agents.calibration {path}: coefficients_mpa must be six finite numbers >= 0")
    made_for_compression = data.get("bond_compression", "none")
    if made_for_compression != a["bond_compression"]:
        raise SceneError(f"agents.calibration {path} was fitted with bond_compression {made_for_compression!r} "
                         f"but the scene uses {a['bond_compression']!r}; use a calibration made with "
                         f"--bond-compression {a['bond_compression']} (shipped: media_paper_bonds for 'odd', "
                         f"media_paper_bonds_tension for 'none') or change agents.bond_compression")
    made_for = data.get("rest_length")
    if made_for and (made_for == "contact") != (a["rest_length"] == "contact"):
        raise SceneError(f"agents.calibration {path} was fitted with rest_length {made_for!r} but the "
                         f"scene uses {a['rest_length']!r}; recalibrate or change agents.rest_length")
    kv = data.get("volume_modulus_mpa", 0.0)
    if not (isinstance(kv, (int, float)) and math.isfinite(kv) and kv >= 0):
        raise SceneError(f"agents.calibration {path}: volume_modulus_mpa must be a number >= 0, got {kv!r}")
    if a["volume_modulus_mpa"]:
        raise SceneError(f"agents.volume_modulus_mpa = {a['volume_modulus_mpa']} with agents.calibration {path}: "
                         f"a calibration carries its own volume modulus ({kv} MPa, fitted with its c_k); "
                         "set volume_modulus_mpa only with coefficients_mpa (calibration = \"\")")
    return coeffs, float(kv)
