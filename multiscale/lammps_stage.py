"""The agent stage of a run in LAMMPS (scene key agents.backend = "lammps", `ab_lammps`).

Three calls replace the Numba path's relax / drive and the virial of `measure`; seeding,
bonding, locating, the per-step record, binning and the files stay those of
`multiscale.pipeline`:

* `relax`: the seeded points relaxed by Hertz repulsion alone inside the geometry's
  fixed mirror walls (`WallGeometry.mirror_walls`, given to LAMMPS as immobile atoms), to
  agents.seed_equilibrium_tol x the characteristic force, as `pipeline.relax` does with
  ``ab_models.relax_overlaps``;
* `drive`: ONE worker run (``ab_lammps.worker`` task "history" under ``mpiexec -n
  agents.lammps_ranks``) for the whole drive: per FE load step the increment W (u_s -
  u_{s-1}) (mm) of every agent in coupling.substeps sub-steps, each followed by
  coupling.relax_iterations FIRE iterations; then the lumen (and, with fixed ends, the end)
  agents put at their final FE positions and held (``coupling.drive._fix_lumen_and_ends``
  gives the components and values), FIRE to coupling.equilibrium_tol x the characteristic
  force within coupling.max_iterations, and the virial stress per agent by paper eq. 4
  (``ab_lammps.runner.virial_stress_eq4``, exact lever arms) divided by the agent volume
  the Numba path uses (`multiscale.measures.agent_virial`: analysis.stress_volume);
* `check_scene`: the LAMMPS venv, checked before the FE runs.

The volumetric many-body term (a calibration with K > 0, e.g. the default
media_paper_bonds) runs in LAMMPS by ``fix external`` (``ab_lammps.worker.Volumetric``).

Differences from the Numba path, by construction: the per-sub-step relaxation is FIRE
(the Numba path takes overdamped steps), so the two agree after the final equilibration,
not step by step; bonds with per-bond rest lengths ("initial") use `CLASSING`'s
rest-length classes (``ab_lammps.prepare.classes``); the settling of bonded "contact"
tissues (`pipeline.bond`) stays in ab_models. A failed or unconverged minimisation is
reported as the Numba path's is (`multiscale.checks.check_convergence`: exit 3).
"""
from __future__ import annotations

import shutil
import time
from dataclasses import replace
from pathlib import Path

import ab_models
import numpy as np
from ab_lammps import prepare, runner
from ab_models.interactions import sphere_volume
from coupling.drive import DriveReport, _final_report, _fix_lumen_and_ends

from .errors import SceneError

#: how the tissue is classed into LAMMPS types for the pipeline: one agent radius is exact;
#: per-bond rest lengths ("initial") in 1024 geometric classes of L / (R_i + R_j) (relative
#: rest-length error <= ln(1.5) / 2048 = 2e-4 at bond_cutoff 1.5); bond tables of 2001 points
#: over strains -0.6..1 (the rest length a node; linear interpolation of eq. 2's force); pair
#: tables from PAIR_INNER x the contact distance s (LAMMPS interpolates F/r linearly in r^2:
#: relative error ~3e-6 at 0.1 s, ~2 % at 0.01 s)
PAIR_INNER = 0.01
CLASSING = prepare.Classing(radius_classes=16, rest_classes=1024, pair_points=20001, bond_points=2001,
                            pair_inner=PAIR_INNER)
#: the worker's work folder inside the run's staging folder (removed when the stage ends)
WORK = "lammps"
#: largest move of an agent per FIRE iteration, x the smallest radius (ab_models' max_step)
MAX_STEP = 0.05


def uses_lammps(scene: dict) -> bool:
    return scene["agents"]["backend"] == "lammps"


def check_scene(scene: dict) -> None:
    """Before the FE runs: ABInputError when .venv-lammps is missing (``make setup-lammps``).
    (What the backend cannot do, mirror images, `multiscale.scene` refuses.)"""
    if runner.lammps_venv() is None:
        raise ab_models.ABInputError("agents.backend = 'lammps': no LAMMPS venv (.venv-lammps or "
                                     "$AB_LAMMPS_VENV); run make setup-lammps")


def _workdir(stage: Path, name: str) -> Path:
    path = Path(stage) / WORK / name
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


def _report(attrs: dict, fchar: float, ftol: float, wall_s: float) -> dict:
    """An equilibration report (as ab_models' EquilibrationReport's dict) of a worker's FIRE."""
    fmax = float(attrs["max_force_n"])
    return {"converged": bool(fmax < ftol), "iterations": int(attrs["iterations"]),
            "max_force_ratio": fmax / fchar, "method": "lammps fire", "wall_s": wall_s}


def _apart_from_walls(points, radius, walls_of):
    """Seeded points (M,3) mm closer than PAIR_INNER x 2 ``radius`` to their own wall image
    (a point within 0.01 R of a surface; LAMMPS's pair table starts there) moved away from
    it to that distance (the Numba relaxation pushes them so at its first steps).
    ``walls_of(points)`` -> (G,3) wall images. Returns (points, number moved)."""
    from scipy.spatial import cKDTree
    near = PAIR_INNER * 2.0 * radius
    points = np.array(points, float)
    moved = np.zeros(len(points), bool)
    for _ in range(4):
        walls = np.asarray(walls_of(points), float).reshape(-1, 3)
        if not len(walls):
            break
        d, k = cKDTree(points).query(walls, distance_upper_bound=near * 1.000001)
        close = np.flatnonzero(d < near)
        if not len(close):
            break
        for w, i in zip(close, k[close]):
            v = points[i] - walls[w]
            n = float(np.linalg.norm(v))
            if n == 0.0:
                raise ab_models.NumericalError(f"a seeded agent lies on its own wall image at {points[i]} mm; "
                                               "change agents.seed")
            points[i] += v / n * 0.5 * (near * 1.001 - n)
            moved[i] = True
    return points, int(moved.sum())


def relax(scene: dict, geometry, planes, history, seeded, stage: Path):
    """`pipeline.relax` in LAMMPS: returns the `pipeline.Seeded` of the relaxed points and
    the LAMMPS record {ranks, iterations}."""
    from .pipeline import Seeded, drop_outside_mesh
    a = scene["agents"]
    if not a["equilibrate_seeded"]:
        return seeded, None
    t0 = time.perf_counter()
    radius = a["radius_mm"]
    points, nudged = _apart_from_walls(seeded.points, radius,
                                       lambda p: geometry.mirror_walls(p, 2 * radius, planes))
    walls = geometry.mirror_walls(points, 2 * radius, planes)
    both = np.concatenate([points, np.asarray(walls, float).reshape(-1, 3)])
    t = ab_models.make_tissue(both, np.full(len(both), float(radius)), cutoff=1.0, rest_length="initial")
    # Hertz alone: no bonds (relax_overlaps' zero-coefficient bonds exert no force)
    m = t.n_agents
    t = replace(t, bond_ptr=np.zeros(m + 1, np.int64), bond_nbr=np.zeros(0, np.int64),
                bond_rest=np.zeros(0, np.float64))
    is_wall = t.order >= len(points)
    t.mobile[:] = ~is_wall[:, None]
    field = ab_models.ForceField(np.zeros(6), B=a["repulsion_b_mpa"])
    work = _workdir(stage, "relax")
    meta = prepare.prepare_system(t, field, work, CLASSING)
    fchar = meta["characteristic_force_n"]
    ftol = a["seed_equilibrium_tol"] * fchar
    ranks = a["lammps_ranks"]
    res, attrs = runner.run_worker(work, "minimize", work / "result.h5", ranks=ranks, timeout=None, ftol=ftol,
                                   maxiter=scene["coupling"]["max_iterations"], dmax=MAX_STEP * radius)
    out = np.empty_like(points)
    out[t.order[~is_wall]] = res["positions"][~is_wall]
    shutil.rmtree(work)
    report = _report(attrs, fchar, ftol, time.perf_counter() - t0)
    out, dropped = drop_outside_mesh(out, history.nodes, history.cells, radius)
    relaxed = Seeded(points=out, min_distance_mm=seeded.min_distance_mm, seeding=seeded.seeding,
                     seed_wall_s=seeded.seed_wall_s, dropped_outside_mesh=seeded.dropped_outside_mesh + dropped,
                     seeded=seeded.seeded, relax_report=report)
    return relaxed, {"ranks": int(attrs["ranks"]), "iterations": int(attrs["iterations"]),
                     "moved_off_wall_images": nudged}


def _volume(scene: dict, geometry, history, tissue):
    """The agent volume (mm^3, scalar or (M,)) of `multiscale.measures.agent_virial`."""
    if scene["analysis"]["stress_volume"] == "tissue":
        return geometry.deformed_wall_volume(history) / float(tissue.n_real)
    return sphere_volume(tissue.radius)


def drive(scene: dict, geometry, history, bonded, operator, stage: Path, on_step=None):
    """`pipeline.drive` and the virial of `pipeline.measure` in one LAMMPS worker run.
    ``bonded.tissue`` is changed in place as the Numba drive changes it (final positions,
    lumen and end agents immobile). Returns (`pipeline.Driven`, virial (M,3,3) MPa of the
    real agents, the LAMMPS record: ranks, version, per-step and final iterations, classing)."""
    from .pipeline import Driven
    t_start = time.perf_counter()
    c = scene["coupling"]
    tissue, field = bonded.tissue, bonded.field
    if tissue.images is not None:  # scene checks refuse sector quarter and mirror_ends before this
        raise SceneError("agents.backend = 'lammps': mirror images are not supported (geometry.sector, "
                         "coupling.mirror_ends)")
    disp = history.displacement
    n_steps = disp.shape[0]
    increments = np.stack([operator.apply(disp[s] - disp[s - 1]) for s in range(1, n_steps)])
    final = tissue.reference + operator.apply(disp[-1])
    diameter = 2.0 * float(np.max(tissue.radius))
    depth = c["lumen_depth_mm"] or diameter
    # the components the Numba drive sets after the last step: NaN where it sets nothing
    marks = replace(tissue, positions=np.full_like(tissue.positions, np.nan), mobile=tissue.mobile.copy())
    n_lumen, n_end = _fix_lumen_and_ends(marks, final, history, geometry.near_lumen, depth, diameter,
                                         fix_ends=scene["loading"]["ends"] == "fixed")
    fixed = np.isfinite(marks.positions)
    work = _workdir(stage, "drive")
    runner.write_history(work / "history.h5", increments, fixed, np.nan_to_num(marks.positions), marks.mobile)
    meta = prepare.prepare_system(tissue, field, work, CLASSING)
    fchar = meta["characteristic_force_n"]
    ftol = c["equilibrium_tol"] * fchar
    ranks = scene["agents"]["lammps_ranks"]
    out = work / "result.h5"
    res, attrs = runner.run_worker(work, "history", out, ranks=ranks, timeout=None, ftol=ftol,
                                   maxiter=c["max_iterations"], dmax=MAX_STEP * float(tissue.radius.min()),
                                   increment=work / "history.h5", substeps=c["substeps"],
                                   relax_iterations=c["relax_iterations"], relax_ftol=0.0)
    report = DriveReport(lumen_depth_mm=float(depth), lumen_agents=n_lumen, end_agents=n_end)
    for s in range(1, n_steps):
        tissue.positions[:] = res["step_positions"][s - 1]
        tissue.invalidate()
        dev = float(np.linalg.norm(tissue.positions - (tissue.reference + operator.apply(disp[s])), axis=1).max())
        report.max_deviation_mm = max(report.max_deviation_mm, dev)
        report.steps.append({"step": s, "load": float(history.load[s]), "wall_s": float(attrs["step_wall_s"][s - 1]),
                             "iterations": int(attrs["step_iterations"][s - 1]), "max_force_ratio": float("nan"),
                             "max_deviation_mm": dev})
        if on_step is not None and s < n_steps - 1:
            on_step(s, float(history.pressure_mpa[s]) * 1e3, tissue)
    tissue.positions[:] = res["positions"]
    tissue.mobile[:] = marks.mobile
    tissue.invalidate()
    eq = _report(attrs, fchar, ftol, float(attrs["equilibrate_wall_s"]))
    report.equilibrate_wall_s = eq["wall_s"]
    _final_report(report, eq, _NoList(), tissue, final)
    report.equilibration.pop("neighbour_rebuilds")  # LAMMPS's own (not counted here)
    report.drive_wall_s = float(np.sum(attrs["step_wall_s"]))
    virial = runner.virial_stress_eq4(out, tissue.positions, tissue.radius,
                                      _volume(scene, geometry, history, tissue))
    shutil.rmtree(Path(stage) / WORK)
    if on_step is not None:
        on_step(n_steps - 1, float(history.pressure_mpa[-1]) * 1e3, tissue)
    report.wall_s = time.perf_counter() - t_start
    record = {"ranks": int(attrs["ranks"]), "lammps_version": int(attrs["lammps_version"]),
              "drive_step_iterations": [int(k) for k in attrs["step_iterations"]],
              "equilibrate_iterations": int(attrs["iterations"]), "atom_types": int(meta["atom_types"]),
              "bond_types": int(meta["bond_types"]), "rest_classes": CLASSING.rest_classes}
    return (Driven(tissue=tissue, field=field, nlist=bonded.nlist, operator=operator, report=report),
            virial, record)


class _NoList:
    """Stands in for the Numba drive's neighbour list in ``_final_report`` (LAMMPS keeps its own)."""

    builds = 0
