"""The agents' bond law of a scene: c_1..c_6 and the volume modulus, from a calibration file
(``agents.calibration``) or from the scene's own ``agents.coefficients_mpa`` and
``agents.volume_modulus_mpa``, with the checks that the calibration fits the scene's bond
mode.

``agents.calibration = "auto"`` (or ``"auto_monotone"``) uses a calibration made for the
scene's own agents: ``ab_models.calibration.calibrate_tests`` on a block seeded as the vessel
is (same radius and Poisson-disc distance, relaxed the same way), with c_k >= 0 ("auto") or the
weaker monotone rule ("auto_monotone"). It is cached in ``calibration_cache_dir()`` under a
hash of everything that changes it (``auto_calibration_key``), with that key as provenance, so
that changing agents.radius_mm picks, or makes once, a matching calibration."""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path

import ab_models
import numpy as np
from ab_models.calibration import calibrate_tests, read_material_json
from fe_models.material import resolve_calibration

from .atomic import write_json
from .errors import SceneError

REPOSITORY = Path(__file__).resolve().parents[1]
#: calibration values that ask for a per-scene calibration, and their coefficient rule
AUTO_CALIBRATIONS = {"auto": "nonnegative", "auto_monotone": "monotone"}
#: the sources whose change invalidates a cached calibration
CALIBRATION_SOURCES = ("ab_models/calibration.py", "ab_models/forcefield.py", "ab_models/kernels.py",
                       "ab_models/volumetric.py", "ab_models/preparation.py", "ab_models/seeding.py")
#: the block of a per-scene calibration in agent radii (~3,000 agents at any radius; a block
#: of 27 x 17 x 17 radii, ~930 agents, had an effective Poisson's ratio 0.35 against 0.44-0.45
#: at 40 x 25 x 25 and 53 x 33 x 33 radii in plane strain)
AUTO_BLOCK_RADII = (40.0, 25.0, 25.0)
#: volume moduli K (MPa) the per-scene calibration chooses from (by its block tests' score;
#: results/error_attribution.md has the vessel's stresses with K = 1 and the choice)
AUTO_VOLUME_MODULI = (1.0, 3.0, 10.0)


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
    path = scene_calibration_path(scene)
    try:
        data = json.loads(path.read_text())
        coeffs = np.asarray(data["coefficients_mpa"], dtype=float)
    except (OSError, ValueError, KeyError) as exc:
        raise SceneError(f"agents.calibration {path}: cannot read coefficients_mpa ({exc})") from None
    rule = data.get("coefficient_rule", "nonnegative")
    if rule == "monotone" and coeffs.shape == (6,) and np.all(np.isfinite(coeffs)):
        if ab_models.forcefield.monotone_violation(coeffs) > 1e-9:
            raise SceneError(f"agents.calibration {path}: coefficients_mpa violate the monotone rule")
    elif coeffs.shape != (6,) or not np.all(np.isfinite(coeffs)) or np.any(coeffs < 0):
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


def bond_coefficient_rule(scene: dict) -> str:
    """The ForceField coefficient rule of the scene's bond law: the calibration file's
    ``coefficient_rule`` ("nonnegative" when absent or without a calibration file)."""
    if not scene["agents"]["calibration"]:
        return "nonnegative"
    try:
        return json.loads(scene_calibration_path(scene).read_text()).get("coefficient_rule", "nonnegative")
    except (OSError, ValueError) as exc:
        raise SceneError(f"agents.calibration: cannot read {exc}") from None


def scene_calibration_path(scene: dict) -> Path:
    """The calibration file of the scene: agents.calibration's file, or for "auto" /
    "auto_monotone" the cached per-scene calibration (made now if not cached)."""
    name = scene["agents"]["calibration"]
    if name in AUTO_CALIBRATIONS:
        return auto_calibration(scene)
    return bond_calibration_path(name)


def calibration_cache_dir() -> Path:
    """Folder of the cached per-scene calibrations: $MULTISCALE_CALIBRATION_CACHE, else
    .cache/ab_calibration in the repository."""
    env = os.environ.get("MULTISCALE_CALIBRATION_CACHE")
    return Path(env) if env else REPOSITORY / ".cache" / "ab_calibration"


def _material_coefficients(scene: dict) -> list:
    """The target C_i0 (MPa) of the media: material.coefficients_mpa, else its calibration."""
    m = scene["material"]
    if m["coefficients_mpa"]:
        return [float(c) for c in m["coefficients_mpa"]]
    return read_material_json(resolve_calibration(m["calibration"])).tolist()


def auto_calibration_key(scene: dict) -> dict:
    """Everything a per-scene calibration depends on: the agents' radius, Poisson-disc distance
    and seeding, bond cutoff, rest length, compression, Hertz B, seed, the target C_i0, the
    coefficient rule and a hash of the calibration code (CALIBRATION_SOURCES)."""
    a = scene["agents"]
    code = hashlib.sha256()
    for src in CALIBRATION_SOURCES:
        code.update((REPOSITORY / src).read_bytes())
    distance = a["min_distance_mm"] or ab_models.default_min_distance(a["radius_mm"], seeding=a["seeding"])
    return {"radius_mm": a["radius_mm"], "min_distance_mm": distance, "seeding": a["seeding"],
            "bond_cutoff": a["bond_cutoff"], "rest_length": a["rest_length"],
            "bond_compression": a["bond_compression"], "repulsion_b_mpa": a["repulsion_b_mpa"],
            "seed": a["seed"], "material_C_i0_mpa": _material_coefficients(scene),
            "coefficient_rule": AUTO_CALIBRATIONS[a["calibration"]],
            "block_mm": [b * a["radius_mm"] for b in AUTO_BLOCK_RADII],
            "volume_moduli_mpa": list(AUTO_VOLUME_MODULI), "code_sha256": code.hexdigest()}


def auto_calibration(scene: dict, log=None) -> Path:
    """Path of the scene's cached per-scene calibration, made (``calibrate_tests``, ~15-25 s
    at r = 0.03 mm) and written with its key as provenance when not cached yet."""
    key = auto_calibration_key(scene)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    path = calibration_cache_dir() / f"{digest}.json"
    if path.is_file():
        return path
    print(f"multiscale: making the bond calibration for agents of {key['radius_mm']:g} mm (once; minutes; "
          f"cached as {path})", flush=True)
    t0 = time.perf_counter()
    record = calibrate_tests(key["material_C_i0_mpa"], rule=key["coefficient_rule"],
                             volume_moduli=AUTO_VOLUME_MODULI, size=key["block_mm"], radius=key["radius_mm"],
                             min_distance=key["min_distance_mm"], cutoff=key["bond_cutoff"], seed=key["seed"],
                             B=key["repulsion_b_mpa"], rest_length=key["rest_length"],
                             bond_compression=key["bond_compression"], log=log)
    record["provenance"] = {"key": key, "made_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                            "wall_s": time.perf_counter() - t0}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, record)
    except OSError as exc:
        raise SceneError(f"agents.calibration auto: cannot write the cache {path}: {exc}") from None
    return path


def agent_layer_tables(scene: dict) -> list[dict]:
    """The scene's [[agents.layers]] tables, inner to outer (empty: one bond law for the
    whole wall, today's scenes). Each names its layer (the same names, in the same order, as
    [[geometry.layers]]) and gives calibration or coefficients_mpa and volume_modulus_mpa."""
    tables = scene["agents"].get("layers", []) or []
    names = [g.get("name") for g in scene["geometry"].get("layers", []) or []]
    if tables and [t.get("name") for t in tables] != names:
        raise SceneError(f"agents.layers: names {[t.get('name') for t in tables]} must be geometry.layers' "
                         f"names {names}, in the same order (inner to outer)")
    return tables


def _layer_scene(scene: dict, k: int, table: dict) -> dict:
    """The scene as one layer's bond law sees it: agents.calibration / coefficients_mpa /
    volume_modulus_mpa of agents.layers[k] and, for an "auto" calibration, the layer's FE
    material (material.layers[k]) as the target."""
    agents = {**scene["agents"], "calibration": table.get("calibration", "") or "",
              "coefficients_mpa": list(table.get("coefficients_mpa", []) or []),
              "volume_modulus_mpa": float(table.get("volume_modulus_mpa", 0.0) or 0.0), "layers": []}
    if not agents["calibration"] and not agents["coefficients_mpa"]:
        raise SceneError(f"agents.layers[{k}] ({table.get('name')!r}): give calibration or coefficients_mpa")
    material = dict(scene["material"])
    fe_layers = material.get("layers", []) or []
    if agents["calibration"] in AUTO_CALIBRATIONS:
        if k >= len(fe_layers):
            raise SceneError(f"agents.layers[{k}] ({table.get('name')!r}): calibration {agents['calibration']!r} "
                             f"needs material.layers[{k}], the layer's FE material it is fitted to")
        material["calibration"] = fe_layers[k].get("calibration", "") or ""
        material["coefficients_mpa"] = list(fe_layers[k].get("coefficients_mpa", []) or [])
    return {**scene, "agents": agents, "material": material}


def layered_bond_parameters(scene: dict) -> tuple[np.ndarray, float, str]:
    """(coefficients, volume modulus K (MPa), coefficient rule) of the scene's bond law.

    Without agents.layers: ``bond_parameters`` and ``bond_coefficient_rule`` of the scene,
    coefficients (6,) MPa, exactly as before layers. With agents.layers: one row of
    c_1..c_6 (MPa) per layer, (L,6) in geometry.layers order, each from its own calibration
    or coefficients (checked as agents.calibration is); the rule is "monotone" when any
    layer's is (a row of c_k >= 0 passes it too). K is one number when the layers share it,
    else a list (L,) in MPa, one per layer (``ab_models.ForceField``; 0 in a layer: no
    volumetric term there)."""
    tables = agent_layer_tables(scene)
    if not tables:
        coefficients, modulus = bond_parameters(scene)
        return coefficients, modulus, bond_coefficient_rule(scene)
    rows, moduli, rules = [], [], []
    for k, table in enumerate(tables):
        sub = _layer_scene(scene, k, table)
        try:
            c, kv = bond_parameters(sub)
            rule = bond_coefficient_rule(sub)
        except SceneError as exc:
            raise SceneError(f"agents.layers[{k}] ({table.get('name')!r}): {exc}") from None
        rows.append(np.concatenate([np.asarray(c, float), np.zeros(6 - len(c))]) if len(c) < 6 else c)
        moduli.append(kv)
        rules.append(rule)
    rule = "monotone" if "monotone" in rules else "nonnegative"
    modulus = float(moduli[0]) if len(set(moduli)) == 1 else [float(k) for k in moduli]
    return np.vstack(rows), modulus, rule
