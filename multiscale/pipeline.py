"""One run of a scene, one function per box of the data flow:

    scene -> run_fe -> (fe_history.h5) -> seed -> relax -> bond -> locate -> drive
          -> measure -> write, and the summary assembled once from their results.

`run_fe` runs on every MPI rank (dolfinx distributes the mesh); the agent part, the coupling
and the analysis run on rank 0 from the gathered FE history file, so a run under
`mpirun -n K` writes the same results as a serial one. Everything shape-specific (the
inside-test of the seeding, wall volumes, surface layers, mirror walls, symmetry planes) is
asked of the scene's `WallGeometry` (`multiscale.geometry`).
"""
from __future__ import annotations

import json
import os
import resource
import time
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path

import ab_models
import coupling
from coupling.cylindrical import cylindrical_components
from coupling.layers import agent_layers, history_layers
import fe_models
import numpy as np
from ab_models import symmetry
from mpi4py import MPI

from . import __version__, checks, lammps_stage, outdir, resume
from .atomic import atomic_path, write_json, write_text
from .binning import LayerBins, bin_layers, compare_layers, layer_grids
from .bond_parameters import layered_bond_parameters
from .errors import SceneError, on_root
from .fe_settings import fe_settings
from .geometry import WallGeometry, geometry_from_scene
from .import_fe import imported_fe
from .measures import (StepRecorder, agent_virial, held_boundary_stress, interface_radii, surface_radii, write_agents_vtp,
                       write_step_outputs)
from .provenance import RESOLVED_SCENE, provenance, provenance_footer, utc_now, write_resolved_scene
from .report import run_report_markdown, table_markdown, write_layered_bins_csv, write_layered_heatmaps
from .scene import ANALYSIS_ITEMS, needs_agents

#: agents snapped onto a symmetry plane keep this x min_distance from each other
#: (`seed`; pairs from the two sides of the plane could otherwise nearly coincide)
PLANAR_DISTANCE = 0.8
@dataclass(frozen=True)
class FEResult:
    """The FE pressurisation: its summary blocks and the history file it wrote."""

    material: dict
    fe: dict
    history_path: Path


@dataclass(frozen=True)
class Seeded:
    """Seeded agent centres (M,3) mm and how they were made (`seed`, `relax`)."""

    points: np.ndarray
    min_distance_mm: float
    seeding: str
    seed_wall_s: float
    dropped_outside_mesh: int
    seeded: int
    relax_report: object = None


@dataclass(frozen=True)
class Bonded:
    """The bonded tissue (real agents and their mirror images; changed in place by `drive`)
    and the force field acting on it; coefficients c_1..c_6 (MPa), (6,) for the whole wall or
    (L,6), one row per wall layer."""

    tissue: ab_models.Tissue
    field: ab_models.ForceField
    nlist: ab_models.NeighbourList
    coefficients: np.ndarray
    volume_modulus: float | list   # MPa; one per layer (L,) when the layers' K differ
    agent_volume: float
    settle_report: object = None


@dataclass(frozen=True)
class Driven:
    """The tissue after driving along the FE history and the final equilibration."""

    tissue: ab_models.Tissue
    field: ab_models.ForceField
    nlist: ab_models.NeighbourList
    operator: coupling.TrilinearInterpolation
    report: coupling.DriveReport


@dataclass(frozen=True)
class Measured:
    """The real agents' state and what it is compared with: surface radii (mm) always,
    the virial stress and the binned FE/AB comparison when the output asks for it: the bins
    of each wall layer (`LayerBins`, inner to outer), the comparison over all of them
    (``stress``, the wall totals) and per layer name (``stress_by_layer``), and the deformed
    layer radii (L+1,) mm the bins were laid out in."""

    tissue: ab_models.Tissue
    radii: dict
    ab_wall_s: float
    virial: np.ndarray | None = None
    ab_cylindrical: np.ndarray | None = None
    layers: list[LayerBins] | None = None
    stress: dict | None = None
    stress_by_layer: dict | None = None
    layer_radii_mm: np.ndarray | None = None
    interfaces: list | None = None   # `measures.interface_radii` (None: one layer)
    analysis_s: float = 0.0


def run_staged(scene: dict, out: Path, overwrite: bool = False, comm=None, progress: bool = True,
               allow_unconverged: bool = False) -> dict:
    """Run the scene into a staging folder beside `out` and swap it in only when complete
    (`multiscale.outdir`); a failed run leaves `out` as it was, a killed one its staging
    folder for `resume_staged` (`multiscale.resume`). The checks of `multiscale.checks` stop
    a run whose result would be wrong (ResultCheckError) unless `allow_unconverged`, which
    keeps it with summary["warnings"]. Returns the summary."""
    comm = MPI.COMM_WORLD if comm is None else comm
    out = Path(out).resolve()
    verdict = checks.Verdict(allow_unconverged)
    token = str(os.getpid()) if comm.rank == 0 else None
    stage = on_root(comm, lambda: _prepare_output(scene, out, overwrite, token, comm.size, verdict))
    return _run_and_commit(scene, stage, out, comm, progress, verdict)


def resume_staged(out: Path, comm=None, progress: bool = True, allow_unconverged: bool = False) -> dict:
    """Continue the killed run of `out` from its staging folder (`multiscale.resume`) with
    the scene stored there; returns the summary (equal to the uninterrupted run's)."""
    comm = MPI.COMM_WORLD if comm is None else comm
    out = Path(out).resolve()
    verdict = checks.Verdict(allow_unconverged)
    token = str(os.getpid()) if comm.rank == 0 else None

    def take_over():
        taken = resume.take_over(resume.find_stage(out), out, token, comm.size)
        outdir.check_target(out, taken[1])
        return taken

    scene, _, stage = on_root(comm, take_over)
    return _run_and_commit(scene, stage, out, comm, progress, verdict)


def _prepare_output(scene: dict, out: Path, overwrite: bool, token: str, ranks: int, verdict) -> Path:
    """Rank 0: check OUT and the scene, remove stale staging folders, make the staging one
    with its restart record (`multiscale.resume`)."""
    outdir.check_target(out, overwrite)
    checks.check_scene(scene, verdict)
    for path, kept in outdir.remove_stale(out):
        if kept:
            print(f"multiscale: kept {path}, a killed run that `multiscale run --resume "
                  f"{path.parent / outdir.run_name(path)}` continues (delete it to discard it)", flush=True)
        else:
            print(f"multiscale: removed {path}, left by a run that no longer runs", flush=True)
    stage = outdir.make_staging(out, token)
    resume.write_record(stage, scene, ranks, overwrite)
    return stage


def _run_and_commit(scene: dict, stage: Path, out: Path, comm, progress: bool, verdict) -> dict:
    """Run into `stage` (restartable) and swap it in as `out`; any failure removes `stage`."""
    def commit():
        resume.remove_restart_files(stage)
        outdir.commit(stage, out)

    try:
        summary = run_scene(scene, stage, comm=comm, progress=progress, verdict=verdict, restartable=True)
        on_root(comm, commit)
    except BaseException:
        if comm.rank == 0:
            outdir.discard(stage)
        raise
    return summary


def run_scene(scene: dict, stage: Path, comm=None, progress: bool = True, verdict=None,
              restartable: bool = False) -> dict:
    """Run the whole scene into `stage` (an empty folder); return the summary dict. A scene
    whose output.items need no agents (`multiscale.scene.needs_agents`) runs the FE alone.
    With ``restartable`` the FE stage and the drive save their progress in `stage` and
    continue from what an earlier, killed run into the same folder saved (`multiscale.resume`)."""
    comm = MPI.COMM_WORLD if comm is None else comm
    verdict = checks.Verdict() if verdict is None else verdict
    t_start = time.perf_counter()
    if needs_agents(scene) and lammps_stage.uses_lammps(scene):
        lammps_stage.check_scene(scene)  # before the FE runs
    if scene["coupling"]["fe_history"]:
        material, fe_block = imported_fe(scene, stage, comm)
        fe = FEResult(material=material, fe=fe_block, history_path=stage / "fe_history.h5")
    elif restartable:
        fe = run_fe_restartable(scene, stage, comm, progress)
    else:
        fe = run_fe(scene, stage, comm, progress)
    # The other ranks wait here for rank 0's agent part; they learn of its failure too.
    return on_root(comm, lambda: _after_fe(scene, stage, fe, progress, t_start, verdict, restartable))


def _after_fe(scene: dict, stage: Path, fe: FEResult, progress: bool, t_start: float, verdict,
              restartable: bool) -> dict:
    """Rank 0: check the FE history, run the agents when asked, write the summary."""
    checks.check_fe_history(coupling.read_fe_history(fe.history_path), verdict)
    if not needs_agents(scene):
        return finish_summary(scene, stage, fe, fe_only_summary(scene, fe), t_start, verdict)
    return run_agents(scene, stage, fe, progress, t_start, verdict, restartable)


def fe_only_summary(scene: dict, fe: FEResult) -> dict:
    """summary.json of a run without agents: the scene, geometry, material and FE blocks."""
    g = scene["geometry"]
    return {"scene": scene["name"], "package_version": __version__,
            "geometry": {"length_mm": g["length_mm"], "inner_radius_mm": g["inner_radius_mm"],
                         "outer_radius_mm": g["outer_radius_mm"], "sector": g["sector"]},
            "material": fe.material, "fe": fe.fe}


def finish_summary(scene: dict, stage: Path, fe: FEResult, summary: dict, t_start: float, verdict) -> dict:
    """Add wall time, peak memory, provenance and the warnings (first key) to the summary;
    drop the FE history when not asked for; write summary.json when asked for."""
    items = set(scene["output"]["items"])
    summary["wall_s"] = time.perf_counter() - t_start
    summary["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    record_provenance(scene, stage, summary, utc_now(summary["wall_s"]))
    if verdict.warnings:
        summary = {"warnings": list(verdict.warnings), **summary}
    if "fe_history" not in items:
        fe.history_path.unlink(missing_ok=True)
    if "summary" in items:
        write_json(stage / "summary.json", summary)
    if "report" in items:
        write_text(stage / "report.md", run_report_markdown(summary, scene["loading"]["ends"], stage))
    return summary


def run_agents(scene: dict, stage: Path, fe: FEResult, progress: bool, t_start: float, verdict=None,
               restartable: bool = False) -> dict:
    """Rank 0: the agent part of the data flow on the FE history, the files, the summary."""
    verdict = checks.Verdict() if verdict is None else verdict
    items = set(scene["output"]["items"])
    history = coupling.read_fe_history(fe.history_path)
    t0 = time.perf_counter()
    geometry = geometry_from_scene(scene, (history.nodes[:, 0].min(), history.nodes[:, 0].max()))
    planes = geometry.symmetry_planes(scene["coupling"]["mirror_ends"])
    lammps, lammps_record = lammps_stage.uses_lammps(scene), {}
    if lammps:  # agents.backend = "lammps": relax, drive, equilibrate and virial in LAMMPS
        seeded, lammps_record["relax"] = lammps_stage.relax(scene, geometry, planes, history,
                                                            seed(scene, geometry, planes, history), stage)
    else:
        seeded = relax(scene, geometry, planes, history, seed(scene, geometry, planes, history), progress)
    checks.check_convergence(stage_reports(seeded=seeded), verdict)  # each stage checked when done
    bonded = bond(scene, geometry, planes, seeded, progress, history)
    checks.check_convergence(stage_reports(bonded=bonded), verdict)
    operator = locate(scene, history, bonded)
    recorder = StepRecorder(scene, geometry, history, operator, bonded.field,
                            stage if "agents_series" in items else None,
                            stage / resume.STEP_RECORD if restartable else None)
    recorder(0, float(history.pressure_mpa[0]) * 1e3, bonded.tissue)  # the reference state
    virial = None
    if lammps:
        driven, virial, lammps_record["drive"] = lammps_stage.drive(scene, geometry, history, bonded, operator,
                                                                    stage, on_step=recorder)
    else:
        driven = drive(scene, geometry, history, bonded, operator, progress,
                       stage / resume.CHECKPOINTS if restartable else None, on_step=recorder)
    checks.check_convergence(stage_reports(driven=driven), verdict)
    measured = measure(scene, geometry, history, driven, t0, analysis=bool(items & ANALYSIS_ITEMS), virial=virial)
    if items & ANALYSIS_ITEMS:
        checks.check_bins(measured.stress, verdict)
    resume.kill_point("write")
    write_s = write(scene, stage, items, bonded, measured, verdict.warnings)
    step_outputs = write_step_outputs(scene, stage, items, history, measured, recorder)
    summary = assemble_summary(scene, fe, planes, seeded, bonded, driven, measured, write_s)
    summary["ab"]["radii_per_step"] = recorder.radii
    summary["ab"]["backend"] = scene["agents"]["backend"]
    if lammps:
        summary["ab"]["lammps_ranks"] = scene["agents"]["lammps_ranks"]
        summary["ab"]["lammps"] = lammps_record
    summary.update(step_outputs)
    return finish_summary(scene, stage, fe, summary, t_start, verdict)


def stage_reports(seeded: Seeded | None = None, bonded: Bonded | None = None,
                  driven: Driven | None = None) -> dict:
    """The equilibration reports of the given agent stages as dicts (None: did not run),
    each with the scene key of its tolerance (`checks.check_convergence`)."""
    reports = {}
    if seeded is not None:
        reports["the pre-equilibration of the seeded agents"] = (_report_dict(seeded.relax_report),
                                                                 "agents.seed_equilibrium_tol")
    if bonded is not None:
        reports["the equilibration of the bonded agents"] = (_report_dict(bonded.settle_report),
                                                             "agents.seed_equilibrium_tol")
    if driven is not None:
        drive = _report_dict(driven.report)
        reports["the final equilibration of the driven agents"] = (drive and drive.get("equilibration"),
                                                                   "coupling.equilibrium_tol")
    return reports


def record_provenance(scene: dict, stage: Path, summary: dict, started_utc: str) -> None:
    """summary["provenance"] (`multiscale.provenance`), scene.resolved.toml in `stage` and
    the provenance footer line under table.md (when written)."""
    summary["provenance"] = provenance(summary, scene, started_utc, MPI.COMM_WORLD.size)
    write_resolved_scene(stage / RESOLVED_SCENE, scene)
    table = stage / "table.md"
    if table.is_file():
        write_text(table, table.read_text().rstrip("\n") + "\n\n" + provenance_footer(summary) + "\n")


def run_fe(scene: dict, stage: Path, comm, progress: bool) -> FEResult:
    """FE pressurisation of the scene's wall on every rank; writes stage/fe_history.h5.
    (The one call of the FE model: its settings come from the scene here.)"""
    blocks = fe_models.run_pressurization(fe_settings(scene), stage, comm=comm, progress=progress)
    return FEResult(material=blocks["material"], fe=blocks["fe"], history_path=stage / "fe_history.h5")


def run_fe_restartable(scene: dict, stage: Path, comm, progress: bool) -> FEResult:
    """`run_fe` saving each load step in `stage` and continuing after those already saved;
    skipped when `stage` holds the complete FE stage (its summary blocks and history)."""
    history_path, done = stage / "fe_history.h5", stage / resume.FE_RESULT
    complete = comm.bcast(done.is_file() and history_path.is_file() if comm.rank == 0 else None, root=0)
    if complete:
        blocks = json.loads(done.read_text())
        return FEResult(material=blocks["material"], fe=blocks["fe"], history_path=history_path)
    blocks = fe_models.run_pressurization(fe_settings(scene), stage, comm=comm, progress=progress,
                                          restartable=True, on_step=lambda k: resume.kill_point("fe_step"))
    if comm.rank == 0:
        write_json(done, blocks)
    comm.barrier()
    resume.kill_point("fe_done")
    return FEResult(material=blocks["material"], fe=blocks["fe"], history_path=history_path)


def min_distance(scene: dict) -> float:
    """The seeding's Poisson-disc distance (mm): agents.min_distance_mm, or derived from the
    radius to reach the paper's agent density."""
    a = scene["agents"]
    return a["min_distance_mm"] or ab_models.default_min_distance(a["radius_mm"], seeding=a["seeding"])


def seed(scene: dict, geometry: WallGeometry, planes, history) -> Seeded:
    """Seed the wall of the FE reference mesh with agents (paper §2.3).

    With symmetry planes the wall is sampled to min_distance/2 beyond each plane and the band
    within min_distance/2 of the plane is snapped onto it (``ab_models.symmetry.snap_to_planes``):
    those agents are their own mirror images, the band keeps the full vessel's agent count,
    and no agent is closer than min_distance to an image; snapped agents closer than
    PLANAR_DISTANCE x min_distance on the plane are thinned out (a few: those from the two
    sides that were nearly above each other)."""
    a = scene["agents"]
    d = min_distance(scene)
    nodes, cells = history.nodes, history.cells
    t0 = time.perf_counter()
    if a["seeding"] == "per_cell":
        corners = nodes[cells]

        def owner(points):
            return coupling.locate(nodes, cells, points)[0]

        points, _ = ab_models.seed_per_cell(corners.min(axis=1), corners.max(axis=1), owner, d, seed=a["seed"])
    else:
        band = 0.5 * d if planes else 0.0
        lower, upper = nodes.min(axis=0) - band, nodes.max(axis=0) + band

        def inside(points):
            return geometry.inside(points, planes, 0.5 * d)

        points = ab_models.seed_poisson_disc(inside, lower, upper, d, seed=a["seed"])
    if planes:
        points = symmetry.snap_to_planes(points, planes, 0.5 * d, PLANAR_DISTANCE * d)
    dropped = 0
    if a["seeding"] != "per_cell":
        points, dropped = drop_outside_mesh(points, nodes, cells, a["radius_mm"])
    return Seeded(points=points, min_distance_mm=float(d), seeding=a["seeding"],
                  seed_wall_s=time.perf_counter() - t0, dropped_outside_mesh=dropped, seeded=int(len(points)))


def drop_outside_mesh(points: np.ndarray, nodes: np.ndarray, cells: np.ndarray, tolerance: float):
    """Points (M,3) mm without those farther than ``tolerance`` mm from every FE cell (the
    coupling's snap distance). Returns (points, number dropped).

    The annulus is sampled and relaxed, the FE wall is faceted: on a coarse mesh the sliver
    between the outer circle and the outer faces (sag R (1 - cos(pi / n_theta))) is wider
    than one agent radius, and agents there would lie outside every cell. (The sliver inside
    the faceted lumen, between the faces and the inner circle, stays empty.) On the shipped
    meshes (64 cells around: sag 0.003 mm) none is dropped."""
    locator = coupling.CellLocator(nodes, cells)
    cell, xi = locator.locate(points)
    if not (cell < 0).any():
        return points, 0
    cell, _, _ = locator.snap(points, cell, xi, tolerance)
    keep = cell >= 0
    return points[keep], int((~keep).sum())


def relax(scene: dict, geometry: WallGeometry, planes, history, seeded: Seeded, progress: bool) -> Seeded:
    """With agents.equilibrate_seeded: resolve the seeded overlaps by Hertz repulsion alone,
    confined to the wall by fixed mirror-image walls (`WallGeometry.mirror_walls`), then drop
    what left the FE mesh. Otherwise the seeded points as they are."""
    a = scene["agents"]
    if not a["equilibrate_seeded"]:
        return seeded
    radius = a["radius_mm"]
    walls = geometry.mirror_walls(seeded.points, 2 * radius, planes)
    points, report = ab_models.relax_overlaps(
        seeded.points, radius, walls, B=a["repulsion_b_mpa"], tol=a["seed_equilibrium_tol"],
        max_iterations=scene["coupling"]["max_iterations"], progress=progress, planes=planes,
        image_depth=ab_models.image_depth(radius, 1.0))
    points, dropped = drop_outside_mesh(points, history.nodes, history.cells, radius)
    return Seeded(points=points, min_distance_mm=seeded.min_distance_mm, seeding=seeded.seeding,
                  seed_wall_s=seeded.seed_wall_s, dropped_outside_mesh=seeded.dropped_outside_mesh + dropped,
                  seeded=seeded.seeded, relax_report=report)


def bond(scene: dict, geometry: WallGeometry, planes, seeded: Seeded, progress: bool, history=None) -> Bonded:
    """Bond the relaxed agents (and their images across the symmetry planes) and set up the
    force field. Each agent's layer is that of the FE cell of ``history`` holding it
    (`coupling.layers.agent_layers`, located once more here in a layered wall, since the
    bond forces depend on it and `locate` needs the settled reference: 0.3 s for 222,000
    agents in the default scene's mesh; all 0 without locating for one layer or ``history``
    None; an agent moved across an interface by the settling keeps its layer), and
    the force field has one coefficient row per layer (`layered_bond_parameters`). With
    rest_length "initial" the reference state carries no bond pre-tension; with "contact"
    every bond longer than R_i + R_j pulls from the start, and the tissue is equilibrated
    once more with its surface layer held in place."""
    a = scene["agents"]
    radius = a["radius_mm"]
    points = seeded.points
    coefficients, volume_modulus, rule = layered_bond_parameters(scene)
    if history is not None and np.ndim(coefficients) == 2:
        names = [t["name"] for t in scene["agents"]["layers"]]
        if names != history_layers(history).names:
            raise SceneError(f"agents.layers {names}: the FE history's wall layers are "
                             f"{history_layers(history).names}; give one agents.layers entry per layer, same names and order")
    layer = geometry.layer_of(points) if history is None else agent_layers(history, points, radius)
    tissue = ab_models.make_mirrored_tissue(points, np.full(len(points), radius), planes,
                                            ab_models.image_depth(radius, a["bond_cutoff"]),
                                            cutoff=a["bond_cutoff"], rest_length=a["rest_length"],
                                            layer=layer)
    nlist = ab_models.NeighbourList(tissue)  # kept for every later force evaluation of this tissue
    # the volumetric term's energy scale: the reference wall volume per agent (plane agents
    # count by their share of the domain, ab_models.symmetry.agent_share)
    agent_volume = geometry.wall_volume() / float(symmetry.agent_share(tissue).sum())
    field = ab_models.ForceField(coefficients, B=a["repulsion_b_mpa"], rest_length=a["rest_length"],
                                 bond_compression=a["bond_compression"], volume_modulus=volume_modulus,
                                 agent_volume=agent_volume, coefficient_rule=rule)
    settle = None
    if a["equilibrate_seeded"] and a["rest_length"] == "contact":
        n_real = tissue.n_real
        held = tissue.mobile.copy()  # images and on-plane axes stay immobile
        tissue.mobile[:n_real] &= ~geometry.surface_layer(tissue.positions[:n_real], 2 * radius)[:, None]
        settle = ab_models.equilibrate(tissue, field, tol=a["seed_equilibrium_tol"],
                                       max_iterations=scene["coupling"]["max_iterations"], progress=progress,
                                       nlist=nlist)
        tissue.mobile[:] = held
        tissue.reference[:] = tissue.positions
    return Bonded(tissue=tissue, field=field, nlist=nlist, coefficients=coefficients,
                  volume_modulus=volume_modulus, agent_volume=agent_volume, settle_report=settle)


def locate(scene: dict, history, bonded: Bonded) -> coupling.TrilinearInterpolation:
    """The interpolation operator W from the FE nodes to the real agents' reference positions.

    Agents seeded in the true annulus lie up to a few um outside the faceted FE walls, and
    equilibration may push surface agents out by a fraction of a radius: both are snapped onto
    the nearest cell within one agent radius (coupling's documented policy)."""
    t = bonded.tissue
    return coupling.build_interpolation(history.nodes, history.cells, t.reference[:t.n_real],
                                        snap_tolerance=scene["agents"]["radius_mm"])


def drive(scene: dict, geometry: WallGeometry, history, bonded: Bonded, operator, progress: bool,
          checkpoint_dir: Path | None = None, on_step=None) -> Driven:
    """Drive the tissue along the FE history, fix its lumen layer (and ends) and equilibrate
    (``coupling.drive_tissue``; ``on_step`` is its per-load-step hook, e.g. a `StepRecorder`);
    with ``checkpoint_dir`` checkpointed there and continued from the checkpoints already there."""
    c = scene["coupling"]
    report = coupling.drive_tissue(
        bonded.tissue, bonded.field, history, operator, ends=scene["loading"]["ends"],
        near_lumen=geometry.near_lumen, lumen_depth=c["lumen_depth_mm"] or None, substeps=c["substeps"],
        relax_iterations=c["relax_iterations"], tol=c["equilibrium_tol"],
        max_iterations=c["max_iterations"], progress=progress, mirror_ends=c["mirror_ends"],
        nlist=bonded.nlist, checkpoint_dir=checkpoint_dir, checkpoint_every=c["checkpoint_every"],
        on_checkpoint=_checkpoint_kill_point, on_step=on_step)
    return Driven(tissue=bonded.tissue, field=bonded.field, nlist=bonded.nlist, operator=operator,
                  report=report)


def _checkpoint_kill_point(path: Path) -> None:
    resume.kill_point("equilibrate" if path.name == "equilibrate.h5" else "drive_step")


def held_boundary(scene: dict, geometry: WallGeometry, history, driven: Driven):
    """With analysis.boundary_virial: the (lumen, ends) masks of the agents the drive's
    final equilibration held (`coupling.held_agents`, the drive's lumen depth), whose
    reactions `measures.boundary_virial` puts on the surfaces; else None."""
    if not scene["analysis"]["boundary_virial"]:
        return None
    t = driven.tissue
    return coupling.held_agents(t, history, geometry.near_lumen, driven.report.lumen_depth_mm,
                                2.0 * float(np.max(t.radius)),
                                scene["loading"]["ends"] == "fixed" and not scene["coupling"]["mirror_ends"])


def measure(scene: dict, geometry: WallGeometry, history, driven: Driven, t0: float,
            analysis: bool, virial: np.ndarray | None = None) -> Measured:
    """The AB surface radii against the FE ones at the same material points and, with
    ``analysis``, the agents' virial stress binned beside the FE cell stresses, layer by
    layer: layer k's bins span its deformed radii (`coupling.layers`: the last step's mean
    interface radii; the lumen and outer edges are the deformed nodes' smallest and largest
    radius, as for the one-layer wall), FE cells are binned by their cell's layer and agents
    by their own (`multiscale.binning.bin_layers`). ``virial``: the real agents' virial
    stress (n_real,3,3) MPa when computed elsewhere (`multiscale.lammps_stage.drive`)."""
    mirrored = driven.tissue  # real agents + images: forces and virial of the real agents include the image bonds
    real = symmetry.real_agents(mirrored)  # radii, bins, counts and files: the real agents only
    radii = surface_radii(scene, geometry, history, real, driven.operator)
    interfaces = interface_radii(history, real, driven.operator, 2 * scene["agents"]["radius_mm"])
    ab_wall_s = time.perf_counter() - t0
    if not analysis:
        return Measured(tissue=real, radii=radii, ab_wall_s=ab_wall_s, interfaces=interfaces)
    ta = time.perf_counter()
    share = symmetry.agent_share(mirrored)
    held = held_boundary(scene, geometry, history, driven)
    if virial is None:
        virial = agent_virial(scene, geometry, history, mirrored, driven.field, driven.nlist, held)
    elif held is not None:  # the pair virial came from LAMMPS; the boundary term from the final positions
        virial = virial + held_boundary_stress(scene, geometry, history, mirrored, driven.field, held, driven.nlist)
    ab_cyl = cylindrical_components(real.positions, virial)
    deformed_nodes = history.nodes + history.displacement[-1]
    r_nodes = np.hypot(deformed_nodes[:, 1], deformed_nodes[:, 2])
    wall_layers = history_layers(history)
    edges = np.array(wall_layers.radii_mm[-1], dtype=float)
    edges[0], edges[-1] = r_nodes.min(), r_nodes.max()
    grids = layer_grids((deformed_nodes[:, 0].min(), deformed_nodes[:, 0].max()), edges, scene["analysis"]["bin_mm"])
    layers = bin_layers(wall_layers.names, grids, history.centre_deformed, history.stress_cylindrical,
                        wall_layers.cell_layer, real.positions, ab_cyl, real.layer, share)
    try:
        stress, by_layer = compare_layers(layers, scene["analysis"]["min_bin_count"])
    except ValueError:
        stress = by_layer = None  # no bin holds both models: checks.check_bins stops the run (or warns)
    return Measured(tissue=real, radii=radii, ab_wall_s=ab_wall_s, virial=virial, ab_cylindrical=ab_cyl,
                    layers=layers, stress=stress, stress_by_layer=by_layer, layer_radii_mm=edges,
                    interfaces=interfaces, analysis_s=time.perf_counter() - ta)


def write(scene: dict, stage: Path, items: set, bonded: Bonded, measured: Measured,
          warnings: list[str] = ()) -> float:
    """Write the asked-for result files into `stage` (`warnings` head table.md); returns the
    seconds the analysis files (bins, table, heatmaps, agents.vtp) took."""
    t0 = time.perf_counter()
    ends = scene["loading"]["ends"]
    if measured.stress is not None:
        if "bins" in items:
            write_layered_bins_csv(stage / "bins.csv", measured.layers)
        if "table" in items:
            write_text(stage / "table.md", table_markdown(measured.stress, measured.radii, ends,
                                                          scene["loading"]["pressure_kpa"], warnings,
                                                          measured.stress_by_layer, measured.interfaces))
        if "heatmaps" in items:
            write_layered_heatmaps(stage / "heatmaps.png", measured.layers, measured.layer_radii_mm,
                                   f"Binned intramural stress (MPa), {scene['name']}, ends {ends}")
        if "agents_vtp" in items:
            write_agents_vtp(stage / "agents.vtp", measured.tissue, measured.virial)
    seconds = time.perf_counter() - t0
    if "agents_h5" in items:
        with atomic_path(stage / "agents.h5") as tmp:
            ab_models.save_tissue(tmp, measured.tissue)
    return seconds


def assemble_summary(scene: dict, fe: FEResult, planes, seeded: Seeded, bonded: Bonded, driven: Driven,
                     measured: Measured, write_s: float) -> dict:
    """summary.json (without the run's total wall_s and peak memory) from the steps' results."""
    g = scene["geometry"]
    real = measured.tissue
    mirrored = driven.tissue
    images = mirrored.images.count if mirrored.images is not None else 0
    pre = bonded.settle_report if bonded.settle_report is not None else seeded.relax_report
    ab = {"agents": int(real.n_agents), "bonds": int(real.n_bonds), "images": int(images),
          "image_bonds": int(mirrored.n_bonds - real.n_bonds),
          "symmetry_planes": [[int(ax), float(pos)] for ax, pos in planes],
          "inner_radius_mm": measured.radii["ab_inner"], "outer_radius_mm": measured.radii["ab_outer"],
          "wall_s": measured.ab_wall_s, "min_distance_mm": seeded.min_distance_mm, "seeding": seeded.seeding,
          "seed_wall_s": seeded.seed_wall_s, "seeded": seeded.seeded,
          "dropped_outside_mesh": seeded.dropped_outside_mesh,
          "bond_coefficients_mpa": np.asarray(bonded.coefficients, float).tolist(),
          "volume_modulus_mpa": bonded.volume_modulus, "agent_volume_mm3": bonded.agent_volume,
          "pre_equilibration": _report_dict(pre), "drive": _report_dict(driven.report)}
    summary = {"scene": scene["name"], "package_version": __version__,
               "geometry": {"length_mm": g["length_mm"], "inner_radius_mm": g["inner_radius_mm"],
                            "outer_radius_mm": g["outer_radius_mm"], "sector": g["sector"]},
               "material": fe.material, "fe": fe.fe, "ab": ab}
    names = [t["name"] for t in g.get("layers", []) or []]
    if len(names) > 1:  # a layered wall: the agents, bond rows and stresses of each layer
        counts = np.bincount(real.layer.astype(np.int64), minlength=len(names))
        ab["layers"] = names
        ab["agents_per_layer"] = {n: int(counts[k]) for k, n in enumerate(names)}
        rows = np.atleast_2d(np.asarray(bonded.coefficients, float))
        ab["bond_coefficients_by_layer_mpa"] = {n: rows[min(k, len(rows) - 1)].tolist() for k, n in enumerate(names)}
    if measured.interfaces is not None:
        ab["interface_radii_mm"] = measured.interfaces
    if measured.stress is not None:
        ab["stress_volume"] = scene["analysis"]["stress_volume"]
        summary["stress"] = measured.stress
        if len(measured.layers) > 1:
            summary["stress_by_layer"] = measured.stress_by_layer
            summary["layer_radii_mm"] = {"deformed_bin_edges": np.asarray(measured.layer_radii_mm).tolist()}
        summary["analysis_wall_s"] = measured.analysis_s + write_s
    return summary


def _report_dict(report) -> dict | None:
    """A step's report (dataclass or dict) as JSON-able plain values; None stays None."""
    if report is None:
        return None
    if is_dataclass(report):
        report = asdict(report)
    if isinstance(report, dict):
        return {k: v for k, v in report.items() if isinstance(v, (int, float, str, bool, list, dict))}
    return {"repr": repr(report)}
