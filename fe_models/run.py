"""Run the FE pressurisation of a scene: mesh, material, load steps, history.

``run_pressurization(scene, out_dir)`` reads the scene sections ``geometry``, ``mesh``,
``material``, ``loading``, ``solver`` and ``output`` (see the default scene), writes
``fe_history.h5`` (always) and ``fe.xdmf`` (if "fe_xdmf" is in output.items) into
``out_dir`` and returns the ``fe`` and ``material`` blocks of the run summary.
Every bad value raises FEInputError with a one-line message before anything is written.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import pathlib
import time

import numpy as np

from .errors import FEInputError
from .material import MODEL, load_calibration, make_material

DEFAULTS = {
    "geometry": {"length_mm": 4.5, "inner_radius_mm": 1.26, "outer_radius_mm": 2.32,
                 "sector": "full"},
    "mesh": {"n_radial": 8, "n_circumferential": 64, "n_axial": 36, "file": ""},
    "material": {"model": MODEL, "calibration": "media_paper", "coefficients_mpa": [],
                 "bulk_shear_ratio": 1000.0, "layers": []},
    "loading": {"pressure_kpa": 13.332, "load_steps": 5, "ends": "fixed", "max_cutbacks": 6},
    "solver": {"linear": "auto", "newton_rtol": 1e-9, "newton_atol": 1e-12,
               "max_newton_iterations": 30},
    "output": {"items": ["fe_history", "fe_xdmf"]},
}
MODELS = (MODEL, "neo_hookean")


def _section(scene, name):
    sec = dict(DEFAULTS[name])
    given = scene.get(name, {}) or {}
    if not isinstance(given, dict):
        raise FEInputError(f"scene section [{name}] must be a table")
    sec.update(given)
    return sec


def _number(sec, section, key, positive=True, integer=False, minimum=None):
    v = sec[key]
    where = f"{section}.{key}"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise FEInputError(f"{where} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise FEInputError(f"{where} must be finite, got {v!r}")
    if integer and float(v) != int(v):
        raise FEInputError(f"{where} must be an integer, got {v!r}")
    if positive and not v > 0:
        raise FEInputError(f"{where} must be positive, got {v!r}")
    if minimum is not None and v < minimum:
        raise FEInputError(f"{where} must be at least {minimum}, got {v!r}")
    return int(v) if integer else float(v)


def _material_from(spec, where, default_ratio):
    """ReducedPolynomial from a table with coefficients_mpa or calibration."""
    model = spec.get("model", MODEL)
    if model not in MODELS:
        raise FEInputError(f"{where}.model must be one of {MODELS}, got {model!r}")
    coeffs = spec.get("coefficients_mpa") or []
    source = "coefficients_mpa"
    calib = None
    if not coeffs:
        name = spec.get("calibration", "")
        if not name:
            raise FEInputError(f"{where}: give coefficients_mpa or a calibration")
        calib = load_calibration(name)
        coeffs = calib["coefficients_mpa"]
        source = calib["path"]
    ratio = spec.get("bulk_shear_ratio", default_ratio)
    if ratio is None and calib is not None:
        ratio = calib.get("bulk_shear_ratio")
    mat = make_material(coeffs, bulk_shear_ratio=ratio, name=spec.get("name", "media"),
                        where=where)
    if model == "neo_hookean" and mat.n_terms != 1:
        raise FEInputError(f"{where}.model neo_hookean takes one coefficient (C10), "
                           f"got {mat.n_terms}")
    return mat, source


def parse_scene(scene):
    """Validated settings of the FE part of a scene (a dict of plain values)."""
    geo, msh = _section(scene, "geometry"), _section(scene, "mesh")
    mat, load = _section(scene, "material"), _section(scene, "loading")
    sol, out = _section(scene, "solver"), _section(scene, "output")
    s = {"mesh_file": str(msh.get("file") or "")}
    if not s["mesh_file"]:
        for k in ("length_mm", "inner_radius_mm", "outer_radius_mm"):
            s[k] = _number(geo, "geometry", k)
        if not s["inner_radius_mm"] < s["outer_radius_mm"]:
            raise FEInputError(f"geometry.inner_radius_mm ({s['inner_radius_mm']}) must be "
                               f"smaller than geometry.outer_radius_mm ({s['outer_radius_mm']})")
        for k in ("n_radial", "n_circumferential", "n_axial"):
            s[k] = _number(msh, "mesh", k, integer=True)
        s["sector"] = geo["sector"]
        if s["sector"] not in ("full", "quarter"):
            raise FEInputError(f"geometry.sector must be 'full' or 'quarter', got {s['sector']!r}")
    ratio = mat.get("bulk_shear_ratio")
    materials, sources = [], []
    layers = mat.get("layers") or []
    if layers:
        if not isinstance(layers, list):
            raise FEInputError("material.layers must be a list of tables")
        bounds = []
        for k, layer in enumerate(layers):
            where = f"material.layers[{k}]"
            if not isinstance(layer, dict):
                raise FEInputError(f"{where} must be a table")
            m, src = _material_from({"model": mat.get("model", MODEL), **layer}, where, ratio)
            materials.append(m)
            sources.append(src)
            if k < len(layers) - 1:
                bounds.append(_number(layer, where, "outer_radius_mm"))
        if any(b2 <= b1 for b1, b2 in zip(bounds, bounds[1:])):
            raise FEInputError("material.layers outer_radius_mm must increase")
        s["layer_bounds"] = bounds
    else:
        m, src = _material_from(mat, "material", ratio)
        materials, sources = [m], [src]
        s["layer_bounds"] = []
    s["materials"], s["material_sources"] = materials, sources
    s["pressure_mpa"] = _number(load, "loading", "pressure_kpa", positive=False,
                                minimum=0) * 1e-3
    s["load_steps"] = _number(load, "loading", "load_steps", integer=True)
    s["max_cutbacks"] = _number(load, "loading", "max_cutbacks", positive=False,
                                integer=True, minimum=0)
    s["ends"] = load["ends"]
    if s["ends"] not in ("fixed", "free"):
        raise FEInputError(f"loading.ends must be 'fixed' or 'free', got {s['ends']!r}")
    from .solver import LINEAR_SOLVERS, SolverOptions
    if sol["linear"] not in LINEAR_SOLVERS:
        raise FEInputError(f"solver.linear must be one of {LINEAR_SOLVERS}, "
                           f"got {sol['linear']!r}")
    s["solver"] = SolverOptions(
        linear=sol["linear"],
        newton_rtol=_number(sol, "solver", "newton_rtol"),
        newton_atol=_number(sol, "solver", "newton_atol", positive=False, minimum=0),
        max_newton_iterations=_number(sol, "solver", "max_newton_iterations", integer=True))
    items = out.get("items", [])
    if not isinstance(items, (list, tuple)):
        raise FEInputError("output.items must be a list")
    s["write_xdmf"] = "fe_xdmf" in items
    return s


def build_mesh(settings, comm):
    from .mesh import read_mesh_file, tube_mesh

    if settings["mesh_file"]:
        return read_mesh_file(settings["mesh_file"], comm)
    # mesh.n_circumferential counts the hexes around the full circumference (scene key);
    # a quarter sector has a quarter of them (tube_mesh takes the sector's own count).
    nt = settings["n_circumferential"]
    if settings["sector"] == "quarter":
        if nt % 4:
            raise FEInputError(f"mesh.n_circumferential = {nt} must be a multiple of 4 for a quarter sector")
        nt //= 4
    return tube_mesh(settings["length_mm"], settings["inner_radius_mm"],
                     settings["outer_radius_mm"], settings["n_radial"],
                     nt, settings["n_axial"], settings["sector"], comm)


def _cell_material(femesh, bounds):
    """Layer index of every local cell from its reference centroid radius."""
    from . import compat

    mesh = femesh.mesh
    n = mesh.topology.index_map(3).size_local + mesh.topology.index_map(3).num_ghosts
    if not bounds:
        return None
    x = mesh.geometry.x[compat.geometry_dofmap(mesh)[:n]].mean(axis=1)
    return np.searchsorted(np.asarray(bounds), np.hypot(x[:, 1], x[:, 2]))


def run_pressurization(scene, out_dir, comm=None, progress=True, solver_overrides=None):
    """Pressurise the scene's tube; write fe_history.h5 (and fe.xdmf); return the summary
    blocks {"fe": {...}, "material": {...}}.

    ``solver_overrides``: extra SolverOptions fields (experiments, benchmarks).
    """
    from mpi4py import MPI

    from . import history
    from .solver import PressurizedTube

    comm = MPI.COMM_WORLD if comm is None else comm
    wall0 = time.perf_counter()
    settings = parse_scene(scene)
    if solver_overrides:
        settings["solver"] = dataclasses.replace(settings["solver"], **solver_overrides)
    out_dir = pathlib.Path(out_dir)
    femesh = build_mesh(settings, comm)
    geom = femesh.geometry
    root_level = logging.root.level     # cffi/distutils raise the root log level on JIT
    try:
        problem = PressurizedTube(femesh, settings["materials"], settings["ends"],
                                  settings["solver"],
                                  _cell_material(femesh, settings["layer_bounds"]))
    finally:
        logging.root.setLevel(root_level)
    gather = history.Gatherer(femesh, problem.V)
    P = settings["pressure_mpa"]
    loads, pressures, disp, local_steps = [0.0], [0.0], [], []
    if comm.rank == 0:
        disp.append(np.zeros((femesh.num_nodes, 3)))
    local_steps.append((0.0, problem.u.x.array.copy()))

    bar = None
    if progress and comm.rank == 0:
        from tqdm import tqdm
        bar = tqdm(total=settings["load_steps"], desc="FE load steps", unit="step",
                   leave=False)

    def on_step(rec, u):
        U = gather.nodal(u)
        loads.append(rec.load)
        pressures.append(rec.pressure_mpa)
        if comm.rank == 0:
            disp.append(U)
        local_steps.append((rec.load, u.x.array.copy()))
        if bar is not None:
            bar.set_postfix(kPa=f"{rec.pressure_mpa * 1e3:.3f}", newton=rec.newton_iterations)
            bar.update(1)

    t_solve = time.perf_counter()
    try:
        problem.pressurize(P, settings["load_steps"], settings["max_cutbacks"], on_step)
    finally:
        if bar is not None:
            bar.close()
    solve_s = time.perf_counter() - t_solve
    sigma, centre = problem.cell_fields()
    stress = gather.cellwise(sigma, (3, 3))
    centres = gather.cellwise(centre, (3,))

    radii = None
    summary_radii = None
    if comm.rank == 0:
        nodes, cells = femesh.nodes, femesh.cells
        radii = np.array([history.surface_radii(nodes, U, geom.inner_radius,
                                                geom.outer_radius, femesh.tol) for U in disp])
        x = nodes[:, 0]
        end0, end1 = np.abs(x - geom.x0) < femesh.tol, np.abs(x - geom.x1) < femesh.tol
        lz = 1.0 + (disp[-1][end1, 0].mean() - disp[-1][end0, 0].mean()) / geom.length
        summary_radii = (float(radii[-1, 0]), float(radii[-1, 1]), float(lz))
    summary_radii = comm.bcast(summary_radii, root=0)

    mats = [m.summary() for m in settings["materials"]]
    material_block = dict(mats[0])
    material_block["source"] = settings["material_sources"][0]
    if len(mats) > 1:
        material_block["layers"] = [dict(m, name=mm.name, source=src) for m, mm, src in
                                    zip(mats, settings["materials"],
                                        settings["material_sources"])]
    fe_block = {
        "cells": int(femesh.num_cells), "nodes": int(femesh.num_nodes),
        "dofs": int(problem.num_dofs), "load_steps": int(settings["load_steps"]),
        "newton_iterations": int(problem.newton_iterations),
        "cutbacks": int(problem.cutbacks),
        "inner_radius_mm": summary_radii[0], "outer_radius_mm": summary_radii[1],
        "axial_stretch": summary_radii[2],
        "pressure_mpa": float(P), "ends": settings["ends"], "sector": geom.sector,
        "mesh": femesh.source,
        "reference": {"length_mm": geom.length, "inner_radius_mm": geom.inner_radius,
                      "outer_radius_mm": geom.outer_radius},
        "linear_solver": problem.linear, "ranks": comm.size,
        "solve_s": solve_s,
    }
    newton = max(problem.newton_iterations, 1)
    fe_block["s_per_newton_iteration"] = solve_s / newton
    fe_block["timings"] = problem.timing_summary()

    attrs = {"units": "mm, N, MPa", "ends": settings["ends"], "sector": geom.sector,
             "pressure_mpa": float(P), "material": material_block,
             "scene": _jsonable(scene), "package_version": history.package_version()}
    write_error = None
    if comm.rank == 0:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            cyl = history.cylindrical_components(stress, centres)
            history.write_history(
                out_dir / history.HISTORY_NAME, nodes=femesh.nodes, cells=femesh.cells,
                loads=loads, pressures=pressures, displacements=np.stack(disp),
                inner_radii=radii[:, 0], outer_radii=radii[:, 1], stress=stress,
                stress_cylindrical=cyl, centre_deformed=centres, attrs=attrs)
        except OSError as exc:
            write_error = f"cannot write {out_dir / history.HISTORY_NAME}: {exc}"
    write_error = comm.bcast(write_error, root=0)
    if write_error:
        raise FEInputError(write_error)
    # file names relative to the run folder (a staged run is renamed after it is written)
    fe_block["history"] = history.HISTORY_NAME
    if settings["write_xdmf"]:
        history.write_xdmf(out_dir, femesh.mesh, problem.u, local_steps, [sigma])
        fe_block["xdmf"] = history.XDMF_NAME
    fe_block["wall_s"] = time.perf_counter() - wall0
    return {"fe": fe_block, "material": material_block}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
