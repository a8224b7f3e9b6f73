"""Scenes: TOML files that say what a run models.

`SCHEMA` is the single source of truth for every scene key: its default, type, unit,
allowed range and meaning. A scene file sets some of these keys; `load_scene` fills the rest
from the defaults, rejects unknown keys, wrong types and out-of-range values with a
`SceneError` naming the key, and applies `--set section.key=value` overrides. A name that
earlier versions accepted (`RENAMED_VALUES`) is rejected with the name that replaces it.
docs/scene-keys.md is generated from `SCHEMA` (`multiscale keys > docs/scene-keys.md`, or
`python scripts/update_scene_keys.py`).
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable

from fe_models.settings import LINEAR_SOLVERS

from .errors import SceneError

OUTPUT_ITEMS = ("summary", "fe_history", "fe_xdmf", "agents_h5", "agents_vtp", "virial",
                "bins", "table", "heatmaps", "radii", "renders", "agents_series", "report")
#: output items of the FE alone: a scene that asks for nothing else runs no agents
FE_ITEMS = frozenset({"summary", "fe_history", "fe_xdmf"})
#: output items that need the virial stress and the (x, r) bins
ANALYSIS_ITEMS = frozenset({"virial", "bins", "table", "heatmaps", "agents_vtp", "renders", "agents_series",
                            "report"})


@dataclass(frozen=True)
class Key:
    default: Any
    kind: type | tuple
    unit: str
    doc: str
    check: Callable[[Any], bool] | None = None
    rule: str = ""


def _positive(v):
    return v > 0


def _nonneg(v):
    return v >= 0


def _choice(*options):
    return (lambda v: v in options), "one of " + ", ".join(repr(o) for o in options)


def _int_range(lo, hi):
    return (lambda v: lo <= v <= hi), f"{lo} <= value <= {hi}"


#: keys of one table of [[geometry.layers]], [[material.layers]], [[agents.layers]]
GEOMETRY_LAYER_KEYS = {"name", "thickness_mm", "n_radial"}
MATERIAL_LAYER_KEYS = {"name", "calibration", "coefficients_mpa", "bulk_shear_ratio"}
AGENT_LAYER_KEYS = {"name", "calibration", "coefficients_mpa", "volume_modulus_mpa"}
#: the wall's layer thicknesses must add up to outer_radius_mm - inner_radius_mm to this (mm)
LAYER_SUM_TOL_MM = 1e-6


def _tables(keys, removed=()):
    """(check, rule) of a list of tables whose keys are among ``keys`` (plus ``removed``, which
    the cross-checks reject with their replacement)."""
    allowed = set(keys) | set(removed)
    return ((lambda v: all(isinstance(x, dict) and set(x) <= allowed for x in v)),
            "tables with keys " + ", ".join(sorted(keys)))


_ENDS = _choice("fixed", "free")
_SECTOR = _choice("full", "quarter")
_LINEAR = _choice(*LINEAR_SOLVERS)
_SEEDING = _choice("per_cell", "global")
_COMPRESSION = _choice("none", "odd")
_REST = _choice("contact", "initial")
_VOLUME = _choice("tissue", "sphere")
_BACKEND = _choice("numba", "lammps")

SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": Key("unnamed", str, "-", "Scene name, copied into summary.json."),
        "description": Key("", str, "-", "Free text."),
    },
    "geometry": {
        "length_mm": Key(4.5, float, "mm", "Tube length along x.", _positive, "> 0"),
        "inner_radius_mm": Key(1.26, float, "mm", "Reference lumen radius Ri.", _positive, "> 0"),
        "outer_radius_mm": Key(2.32, float, "mm", "Reference outer radius Ro (> Ri).", _positive, "> 0"),
        "sector": Key("full", str, "-", "'full' tube (periodic in theta, no seam) or 'quarter' "
                      "(0 <= theta <= pi/2 with symmetry planes; agents mirrored).", *_SECTOR),
        "layers": Key([], list, "-", "Wall layers, inner (0, intima) to outer, as [[geometry.layers]] "
                      "tables: name, thickness_mm (unloaded, > 0; the thicknesses add up to "
                      "outer_radius_mm - inner_radius_mm within 1e-6 mm; each at least one agent "
                      "diameter when agents run), n_radial (optional, >= 1: hex cells through the layer; "
                      "absent: mesh.n_radial shared out in proportion to thickness, at least one a "
                      "layer). The mesh has node planes on the interfaces and each cell carries its "
                      "layer. Empty: one layer 'wall'. With layers, material.layers (and agents.layers "
                      "when agents run) need one table per layer, same names, same order.",
                      *_tables(GEOMETRY_LAYER_KEYS)),
    },
    "mesh": {
        "n_radial": Key(8, int, "-", "Hex layers through the wall.", *_int_range(1, 512)),
        "n_circumferential": Key(64, int, "-", "Hexes around the full circumference (a quarter "
                                 "sector uses a quarter of them; multiple of 4).", *_int_range(4, 4096)),
        "n_axial": Key(36, int, "-", "Hexes along the length (even, so a node plane lies at "
                       "mid-length).", *_int_range(2, 4096)),
        "file": Key("", str, "-", "Hex mesh file read through meshio (.inp, .msh); overrides the "
                    "structured tube when non-empty."),
    },
    "material": {
        "model": Key("reduced_polynomial", str, "-", "Hyperelastic law: Abaqus-style reduced "
                     "polynomial (neo-Hookean = one coefficient).", *_choice("reduced_polynomial")),
        "calibration": Key("media_paper", str, "-", "Shipped calibration name "
                           "(fe_models/data/NAME.json) or a path to a calibration JSON."),
        "coefficients_mpa": Key([], list, "MPa", "C_i0, i = 1..N (N <= 6); non-empty overrides "
                                "`calibration`.", lambda v: len(v) <= 6, "at most 6 numbers"),
        "bulk_shear_ratio": Key(1000.0, float, "-", "kappa / mu with mu = 2 C10; D1 = 2/kappa.",
                                _positive, "> 0"),
        "layers": Key([], list, "-", "Per-layer coefficient sets, one per geometry.layers table "
                      "(same names, same order), as [[material.layers]] tables: name, calibration or "
                      "coefficients_mpa, bulk_shear_ratio (absent: the wall's). Empty: one material "
                      "for the whole wall (only without geometry.layers).",
                      *_tables(MATERIAL_LAYER_KEYS, removed=("outer_radius_mm",))),
    },
    "loading": {
        "pressure_kpa": Key(13.332, float, "kPa", "Lumen pressure at the end of the ramp "
                            "(100 mmHg = 13.332 kPa).", _nonneg, ">= 0"),
        "load_steps": Key(5, int, "-", "Equal load steps of the ramp (each recorded in the "
                          "FE history).", *_int_range(1, 10000)),
        "ends": Key("fixed", str, "-", "'fixed': ends held in their planes (u_x = 0); 'free': "
                    "only rigid motion suppressed.", *_ENDS),
        "max_cutbacks": Key(6, int, "-", "Step halvings allowed when Newton fails before the "
                            "run stops with an error.", *_int_range(0, 30)),
    },
    "solver": {
        "linear": Key("auto", str, "-", "Linear solver: 'auto' (structured tube: lagged_lu up to 1M dofs, "
                      "gmg beyond; other meshes: lagged_lu up to 1.5M dofs, gamg beyond), 'lagged_lu' (GMRES "
                      "preconditioned by a reused MUMPS LU), 'mumps' (fresh LU each iteration), 'gamg' (GMRES + "
                      "smoothed-aggregation AMG), 'gmg' (GMRES + geometric multigrid on the structured tube). "
                      "Costs: docs/fe_models.md.", *_LINEAR),
        "newton_rtol": Key(1e-9, float, "-", "Newton relative residual tolerance.", _positive, "> 0"),
        "newton_atol": Key(1e-12, float, "N", "Newton absolute residual tolerance.", _positive, "> 0"),
        "max_newton_iterations": Key(30, int, "-", "Newton iterations per step before cutback.",
                                     *_int_range(1, 1000)),
    },
    "agents": {
        "radius_mm": Key(0.03, float, "mm", "Agent (cell) radius; the paper's 0.015 mm gives "
                         "~1.77M agents in its vessel, the default 0.03 mm ~222k.", _positive, "> 0"),
        "min_distance_mm": Key(0.0, float, "mm", "Poisson-disc minimum distance; 0 derives it "
                               "from the radius to reach the paper's agent density.", _nonneg, ">= 0"),
        "seeding": Key("global", str, "-", "'global' (one Poisson-disc sample of the wall) or "
                       "'per_cell' (paper: each FE hex on its own; crowds the cell interfaces).", *_SEEDING),
        "bond_cutoff": Key(1.5, float, "-", "Bonds to neighbours with d < cutoff (R_i + R_j); 1.5 gives "
                           "~11.5 bonds an agent (1.2 gives ~5.8, below rigidity).",
                           lambda v: v >= 1.0, ">= 1"),
        "rest_length": Key("initial", str, "-", "Bond rest length: 'initial' (ISR3D: length at "
                           "bonding, stress-free reference) or 'contact' (paper: R_i + R_j, bonds "
                           "pre-tensioned).", *_REST),
        "bond_compression": Key("odd", str, "-", "'odd': a bond shorter than its rest length pushes "
                                "(odd extension of its polynomial), so the stress-free network resists "
                                "compression as the paper's pre-tensioned one does; 'none': tension only "
                                "(paper eq. 2 as written, ISR3D). Must match the calibration's mode.",
                                *_COMPRESSION),
        "coefficients_mpa": Key([0.05, 0.0, 0.0, 0.0, 0.0, 180.0], list, "MPa",
                                "Bond polynomial c_1..c_6 (>= 0; ISR3D media defaults).",
                                lambda v: len(v) == 6 and all(c >= 0 for c in v),
                                "six numbers >= 0"),
        "volume_modulus_mpa": Key(0.0, float, "MPa", "Bulk modulus K of the volumetric many-body "
                                  "term (ab_models.volumetric) used with coefficients_mpa; a calibration "
                                  "carries its own K (media_paper_bonds: 1.0), so set it only with "
                                  "calibration = \"\". 0: the paper's pair model.", _nonneg, ">= 0"),
        "calibration": Key("auto", str, "-", "Agent bond calibration. 'auto' / 'auto_monotone': "
                           "a multi-test calibration made for this scene's agents (c_k >= 0 / bond "
                           "force monotone; K chosen from 1, 3, 10 MPa), cached by its parameters "
                           "(docs/ab_models.md); or a shipped name (ab_models/data/NAME.json) or a "
                           "JSON from `multiscale calibrate agents`; empty uses coefficients_mpa and "
                           "volume_modulus_mpa. Shipped: media_paper_bonds (plane strain at 0.015 mm, "
                           "K = 1 MPa), media_paper_bonds_pair (pair forces only), "
                           "media_paper_bonds_tension (bond_compression 'none')."),
        "layers": Key([], list, "-", "Per-layer bond sets, one per geometry.layers table (same "
                      "names, same order; needed when agents run), as [[agents.layers]] tables: name, "
                      "calibration or coefficients_mpa (six numbers >= 0), volume_modulus_mpa. Empty: "
                      "the agents.* set for the whole wall (only without geometry.layers).",
                      *_tables(AGENT_LAYER_KEYS)),
        "repulsion_b_mpa": Key(0.2, float, "MPa", "Elastic constant B of the Hertz repulsion.",
                               _positive, "> 0"),
        "seed": Key(0, int, "-", "Random seed of the seeding.", _nonneg, ">= 0"),
        "equilibrate_seeded": Key(True, bool, "-", "Equilibrate the seeded tissue before driving "
                                  "(closes per-cell gaps and overlaps; surface layer held)."),
        "seed_equilibrium_tol": Key(1e-2, float, "-", "Residual-force tolerance of that "
                                    "equilibration (x characteristic force).", _positive, "> 0"),
        "backend": Key("numba", str, "-", "Engine of the agent stage (relax the seeded tissue, drive, "
                       "equilibrate, virial stress): 'numba' (ab_models, one process) or 'lammps' "
                       "(ab_lammps: LAMMPS under `mpiexec -n agents.lammps_ranks`, needs `make setup-lammps`; "
                       "no symmetry planes or mirror ends: docs/lammps.md).", *_BACKEND),
        "lammps_ranks": Key(1, int, "-", "MPI ranks of the LAMMPS process group (agents.backend = "
                            "'lammps'; `multiscale run --lammps-ranks K` sets it too).", *_int_range(1, 100000)),
    },
    "coupling": {
        "substeps": Key(4, int, "-", "Sub-steps of each FE load step while agents follow "
                        "their trajectories.", *_int_range(1, 1000)),
        "relax_iterations": Key(10, int, "-", "Relaxation iterations after each sub-step (the "
                                "final state does not depend on it: results/tradeoff.md, knob relax).",
                                *_int_range(0, 100000)),
        "equilibrium_tol": Key(1e-4, float, "-", "Equilibrium when the largest residual force "
                               "< tol x characteristic force (ISR3D uses 1e-3, which can stop the "
                               "wall's slow outward relaxation early).", _positive, "> 0"),
        "max_iterations": Key(20000, int, "-", "Iteration limit of the final equilibration.",
                              *_int_range(1, 10**8)),
        "lumen_depth_mm": Key(0.0, float, "mm", "Agents within this depth of the lumen are fixed "
                              "after driving; 0 means one agent diameter.", _nonneg, ">= 0"),
        "fe_history": Key("", str, "-", "An FE history file (fe_history.h5, e.g. from `multiscale "
                          "import-fe`) that drives the agents instead of the FE stage; empty runs the FE. "
                          "Its mesh, material and load steps are taken from the file; geometry.*, "
                          "loading.ends and loading.pressure_kpa must agree with it (docs/coupling.md)."),
        "checkpoint_every": Key(1000, int, "-", "Iterations between two checkpoints of the "
                                "final equilibration (restart with `multiscale run --resume`); "
                                "the drive is also checkpointed after each FE load step.",
                                *_int_range(1, 10**8)),
        "mirror_ends": Key(False, bool, "-", "Mirror the agents across the two end planes "
                           "(x' = 2 x_end - x) instead of fixing the end agents axially, so a short "
                           "slab models the mid-length of a long tube; only with loading.ends = "
                           "'fixed'."),
    },
    "analysis": {
        "bin_mm": Key(0.32, float, "mm", "Edge of the square (x, r) bins (paper: 0.32 mm).",
                      _positive, "> 0"),
        "stress_volume": Key("tissue", str, "-", "Virial volume: 'tissue' (wall volume per agent, "
                             "volume-consistent) or 'sphere' (paper eq. 4).", *_VOLUME),
        "min_bin_count": Key(1, int, "-", "Bins with fewer points in either model are left out "
                             "of the comparison.", *_int_range(1, 10**6)),
        "boundary_virial": Key(True, bool, "-", "Add to each held lumen (end) agent the stress of "
                               "its reaction acting on the lumen surface (end plane) rather than at "
                               "its centre (docs/design.md); false: the pair virial alone."),
    },
    "output": {
        "items": Key(list(OUTPUT_ITEMS[:3]) + ["agents_vtp", "bins", "table", "heatmaps", "radii", "renders",
                                               "report"], list,
                     "-", "What the run computes and writes: " + ", ".join(OUTPUT_ITEMS) + ". Only "
                     "FE items (" + ", ".join(sorted(FE_ITEMS)) + "): the FE runs alone, no agents.",
                     lambda v: all(i in OUTPUT_ITEMS for i in v), "items from the list"),
    },
}


#: values earlier versions accepted as aliases, per key: old value -> the value that replaces it
RENAMED_VALUES: dict[str, dict[str, str]] = {
    "agents.rest_length": {"tissue": "initial"},
}


def defaults() -> dict:
    """The scene with every key at its default, as a nested dict."""
    out: dict = {}
    for section, keys in SCHEMA.items():
        target = out if section == "" else out.setdefault(section, {})
        for name, key in keys.items():
            target[name] = copy.deepcopy(key.default)
    return out


def _coerce(where: str, key: Key, value):
    renamed = RENAMED_VALUES.get(where, {})
    if isinstance(value, str) and value in renamed:
        raise SceneError(f"scene key {where} = {value!r} is no longer accepted: use {renamed[value]!r} "
                         "(the same setting under its one name)")
    kind = key.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind is float:
        if not isinstance(value, float) or not math.isfinite(value):
            raise SceneError(f"scene key {where}: expected a finite number, got {value!r}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"scene key {where}: expected an integer, got {value!r}")
    elif kind is bool:
        if not isinstance(value, bool):
            raise SceneError(f"scene key {where}: expected true or false, got {value!r}")
    elif kind is str:
        if not isinstance(value, str):
            raise SceneError(f"scene key {where}: expected a string, got {value!r}")
    elif kind is list:
        if not isinstance(value, list):
            raise SceneError(f"scene key {where}: expected a list, got {value!r}")
        if where.endswith("_mpa"):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       for v in value):
                raise SceneError(f"scene key {where}: expected a list of finite numbers, got {value!r}")
            value = [float(v) for v in value]
    if key.check is not None and not key.check(value):
        raise SceneError(f"scene key {where} = {value!r} is out of range: must be {key.rule}")
    return value


def _merge(scene: dict, data: dict, origin: str) -> None:
    for name, value in data.items():
        if isinstance(value, dict):
            if name not in SCHEMA or name == "":
                raise SceneError(f"{origin}: unknown scene section [{name}] "
                                 f"(known: {', '.join(s for s in SCHEMA if s)})")
            for key, v in value.items():
                if key not in SCHEMA[name]:
                    raise SceneError(f"{origin}: unknown scene key {name}.{key} "
                                     f"(known in [{name}]: {', '.join(SCHEMA[name])})")
                scene[name][key] = _coerce(f"{name}.{key}", SCHEMA[name][key], v)
        else:
            if name not in SCHEMA[""]:
                raise SceneError(f"{origin}: unknown top-level scene key {name!r}")
            scene[name] = _coerce(name, SCHEMA[""][name], value)


def _cross_checks(scene: dict) -> None:
    g = scene["geometry"]
    if g["inner_radius_mm"] >= g["outer_radius_mm"]:
        raise SceneError(f"geometry: inner_radius_mm = {g['inner_radius_mm']} must be smaller "
                         f"than outer_radius_mm = {g['outer_radius_mm']}")
    m = scene["mesh"]
    if not m["file"]:
        if m["n_circumferential"] % 4:
            raise SceneError(f"mesh.n_circumferential = {m['n_circumferential']} must be a "
                             "multiple of 4 (symmetry planes need node planes)")
        if m["n_axial"] % 2:
            raise SceneError(f"mesh.n_axial = {m['n_axial']} must be even (a node plane at "
                             "mid-length holds the free-ends case)")
    if scene["coupling"]["mirror_ends"] and scene["loading"]["ends"] != "fixed":
        raise SceneError(f"coupling.mirror_ends = true needs loading.ends = 'fixed' (got "
                         f"{scene['loading']['ends']!r}): only fixed end planes stay in place")
    _backend_checks(scene)
    coeffs = scene["material"]["coefficients_mpa"]
    if coeffs and coeffs[0] <= 0:
        raise SceneError(f"material.coefficients_mpa: C10 = {coeffs[0]} must be > 0")
    _layer_checks(scene)


def _backend_checks(scene: dict) -> None:
    """What agents.backend = 'lammps' cannot do (SceneError naming the key): mirror images."""
    if scene["agents"]["backend"] != "lammps":
        return
    if scene["geometry"]["sector"] != "full":
        raise SceneError(f"geometry.sector = {scene['geometry']['sector']!r}: agents.backend = 'lammps' "
                         "needs 'full' (no symmetry planes, mirror images are not supported in LAMMPS)")
    if scene["coupling"]["mirror_ends"]:
        raise SceneError("coupling.mirror_ends = true: agents.backend = 'lammps' needs false (mirror images "
                         "across the end planes are not supported in LAMMPS)")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _geometry_layer_checks(scene: dict) -> list[str]:
    """The names of geometry.layers after checking each table and their sum (SceneError)."""
    g = scene["geometry"]
    names = []
    for k, t in enumerate(g["layers"]):
        where = f"geometry.layers[{k}]"
        name = t.get("name")
        if not isinstance(name, str) or not name:
            raise SceneError(f"{where}.name must be a non-empty string, got {name!r}")
        if name in names:
            raise SceneError(f"{where}.name = {name!r}: duplicate layer name (each layer needs its own)")
        names.append(name)
        h = t.get("thickness_mm")
        if not _is_number(h) or not h > 0:
            raise SceneError(f"{where}.thickness_mm = {h!r} ({name}) must be a number > 0 (mm, unloaded)")
        if "n_radial" in t:
            n = t["n_radial"]
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 512:
                raise SceneError(f"{where}.n_radial = {n!r} ({name}) must be an integer, 1 <= n_radial <= 512")
    if not names:
        return names
    total = sum(float(t["thickness_mm"]) for t in g["layers"])
    wall = g["outer_radius_mm"] - g["inner_radius_mm"]
    if abs(total - wall) > LAYER_SUM_TOL_MM:
        raise SceneError(f"geometry.layers thickness_mm add up to {total:.9g} mm, but the wall is "
                         f"outer_radius_mm - inner_radius_mm = {wall:.9g} mm (within {LAYER_SUM_TOL_MM:g} mm)")
    return names


def _match_layers(section: str, tables: list, names: list[str]) -> None:
    """SceneError unless ``section``.layers has one table per wall layer, same names and order."""
    got = [t.get("name") for t in tables]
    for k, name in enumerate(names):
        if k >= len(got):
            raise SceneError(f"{section}.layers: no table for layer {name!r} (geometry.layers[{k}]); "
                             f"give one [[{section}.layers]] per wall layer, inner to outer")
        if got[k] != name:
            raise SceneError(f"{section}.layers[{k}].name = {got[k]!r} must be {name!r} (the names and "
                             "order of geometry.layers)")
    if len(got) > len(names):
        raise SceneError(f"{section}.layers has {len(got)} tables for {len(names)} wall layers "
                         f"(geometry.layers: {', '.join(map(repr, names)) or 'none'})")


def _layer_checks(scene: dict) -> None:
    """Cross-checks of geometry.layers, material.layers and agents.layers (SceneError)."""
    for k, t in enumerate(scene["material"]["layers"]):
        if "outer_radius_mm" in t:
            raise SceneError(f"material.layers[{k}].outer_radius_mm is no longer accepted: give each "
                             "layer's unloaded thickness as geometry.layers thickness_mm (inner to outer)")
    names = _geometry_layer_checks(scene)
    mat, agents = scene["material"], scene["agents"]
    if not names:
        for section in ("material", "agents"):
            if scene[section]["layers"]:
                raise SceneError(f"{section}.layers needs geometry.layers (the wall's layers with their "
                                 "thicknesses); without it the wall is one layer")
        return
    _match_layers("material", mat["layers"], names)
    for k, t in enumerate(mat["layers"]):
        where = f"material.layers[{k}]"
        c = t.get("coefficients_mpa", [])
        if not isinstance(c, list) or len(c) > 6 or not all(_is_number(v) for v in c) or (c and not c[0] > 0):
            raise SceneError(f"{where}.coefficients_mpa = {c!r} must be 1..6 numbers C_i0 (MPa) with C10 > 0")
        if not c and not (isinstance(t.get("calibration"), str) and t.get("calibration")):
            raise SceneError(f"{where} ({t['name']}): give calibration or coefficients_mpa")
        if "bulk_shear_ratio" in t and not (_is_number(t["bulk_shear_ratio"]) and t["bulk_shear_ratio"] > 0):
            raise SceneError(f"{where}.bulk_shear_ratio = {t['bulk_shear_ratio']!r} must be a number > 0")
    if not needs_agents(scene):
        return
    _match_layers("agents", agents["layers"], names)
    for k, t in enumerate(agents["layers"]):
        where = f"agents.layers[{k}]"
        c = t.get("coefficients_mpa", [])
        if not isinstance(c, list) or (c and (len(c) != 6 or not all(_is_number(v) and v >= 0 for v in c))):
            raise SceneError(f"{where}.coefficients_mpa = {c!r} must be six numbers >= 0 (MPa)")
        if not c and not (isinstance(t.get("calibration"), str) and t.get("calibration")):
            raise SceneError(f"{where} ({t['name']}): give calibration or coefficients_mpa")
        if "volume_modulus_mpa" in t and not (_is_number(t["volume_modulus_mpa"]) and t["volume_modulus_mpa"] >= 0):
            raise SceneError(f"{where}.volume_modulus_mpa = {t['volume_modulus_mpa']!r} must be a number >= 0")
    diameter = 2.0 * agents["radius_mm"]
    for k, t in enumerate(scene["geometry"]["layers"]):
        if t["thickness_mm"] < diameter:
            raise SceneError(f"geometry.layers[{k}].thickness_mm = {t['thickness_mm']} ({t['name']}) is "
                             f"thinner than one agent diameter (2 x agents.radius_mm = {diameter:g} mm)")


def needs_agents(scene: dict) -> bool:
    """True when the scene's output.items ask for anything beyond the FE (`FE_ITEMS`)."""
    return not set(scene["output"]["items"]) <= FE_ITEMS


def needs_bins(scene: dict) -> bool:
    """True when the scene's output.items need the virial stress and the bins."""
    return bool(set(scene["output"]["items"]) & ANALYSIS_ITEMS)


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse one `section.key=value` override; the value is a TOML literal or a bare string."""
    if "=" not in text:
        raise SceneError(f"--set {text!r}: expected section.key=value")
    path, raw = text.split("=", 1)
    parts = path.strip().split(".")
    if len(parts) == 1:
        section, key = "", parts[0]
    elif len(parts) == 2:
        section, key = parts
    else:
        raise SceneError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def builtin_scene_path(name: str) -> Path:
    return Path(str(resources.files("multiscale") / "scenes" / f"{name}.toml"))


def builtin_scenes() -> list[str]:
    folder = resources.files("multiscale") / "scenes"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scene(path: str | Path | None = None, overrides: list[str] = ()) -> dict:
    """Load a scene: a TOML path, a built-in scene name, or None for the default scene."""
    scene = defaults()
    if path is None:
        path = builtin_scene_path("default")
    path = Path(path)
    if not path.exists() and path.suffix != ".toml" and builtin_scene_path(str(path)).exists():
        path = builtin_scene_path(str(path))
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SceneError(f"scene file {path} not found (built-in scenes: "
                         f"{', '.join(builtin_scenes())})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"scene file {path} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene file {path} is not valid TOML: {exc}") from None
    _merge(scene, data, str(path))
    for text in overrides:
        section, key, value = parse_override(text)
        _merge(scene, {section: {key: value}} if section else {key: value}, f"--set {text}")
    _cross_checks(scene)
    scene["_source"] = str(path)
    return scene


def markdown_table() -> str:
    """Every scene key with unit, default and meaning, as a Markdown table."""
    rows = ["| key | unit | default | allowed | meaning |", "|---|---|---|---|---|"]
    for section, keys in SCHEMA.items():
        for name, key in keys.items():
            full = f"{section}.{name}" if section else name
            default = key.default
            shown = f"`{default!r}`" if not isinstance(default, str) else f"`\"{default}\"`"
            rows.append(f"| `{full}` | {key.unit} | {shown} | {key.rule or '-'} | {key.doc} |")
    return "\n".join(rows)


def scene_keys_document() -> str:
    """docs/scene-keys.md: every scene key, generated from `SCHEMA`."""
    renamed = "\n".join(f"* `{key}`: {old!r} is now {new!r}" for key, names in RENAMED_VALUES.items()
                         for old, new in names.items())
    return "\n".join([
        "# Scene keys", "",
        "Every key a scene file (TOML) or `--set section.key=value` can set, with its unit, "
        "default and allowed values. A scene sets only the keys it changes; the rest take "
        "these defaults. Unknown keys, wrong types and values out of range stop the run "
        "with an error naming the key.", "",
        "This file is generated from `multiscale/scene.py` (`SCHEMA`): after changing a key "
        "there, run `python scripts/update_scene_keys.py` (or `multiscale keys > "
        "docs/scene-keys.md`); a test checks that the two agree.", "",
        markdown_table(), "",
        "## Names no longer accepted", "",
        "A scene that uses one of these gets an error naming its replacement:", "",
        renamed, ""])
