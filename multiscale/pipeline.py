"""One run of a scene: FE pressurisation -> agent seeding -> coupling -> analysis.

The FE part runs on every MPI rank (dolfinx distributes the mesh); the agent part, the
coupling and the analysis run on rank 0 from the gathered FE history file, so a run under
`mpirun -n K` writes the same results as a serial one.
"""
from __future__ import annotations

import json
import math
import resource
import time
from pathlib import Path

import numpy as np

from . import __version__
from .atomic import write_json, write_text
from .binning import COMPONENTS, BinGrid, compare_bins, cylindrical_components
from .report import table_markdown, write_bins_csv, write_heatmaps

PAPER_AGENTS = 1_767_269
#: agents snapped onto a symmetry plane keep this x min_distance from each other
#: (`seed_agents`; pairs from the two sides of the plane could otherwise nearly coincide)
PLANAR_DISTANCE = 0.8
PAPER_WALL_VOLUME_MM3 = math.pi * (2.32**2 - 1.26**2) * 4.5


def wall_volume(scene: dict) -> float:
    """Reference wall volume of the scene's tube (mm^3), a quarter of it for a quarter sector."""
    g = scene["geometry"]
    v = math.pi * (g["outer_radius_mm"] ** 2 - g["inner_radius_mm"] ** 2) * g["length_mm"]
    return v / 4 if g["sector"] == "quarter" else v


def expected_agents(scene: dict) -> int:
    """Agents the scene's wall holds at the paper's density scaled by (0.015 mm / radius)^3."""
    density = PAPER_AGENTS / PAPER_WALL_VOLUME_MM3 * (0.015 / scene["agents"]["radius_mm"]) ** 3
    return int(round(density * wall_volume(scene)))


def bond_calibration_path(name_or_path: str) -> Path:
    """A shipped agent calibration (ab_models/data/NAME.json) or a path to one."""
    path = Path(name_or_path)
    if path.suffix != ".json" and not path.exists():
        import ab_models
        path = Path(ab_models.__file__).resolve().parent / "data" / f"{name_or_path}.json"
    return path


def bond_coefficients(scene: dict) -> np.ndarray:
    """The bond c_1..c_6 (MPa) of the scene: from its calibration file or its coefficients."""
    return bond_parameters(scene)[0]


def bond_parameters(scene: dict) -> tuple[np.ndarray, float]:
    """(c_1..c_6 in MPa, volume modulus K in MPa) of the scene: both from its calibration
    file (fitted together; K = 0 in a calibration without one), or coefficients_mpa and
    volume_modulus_mpa when agents.calibration is empty."""
    a = scene["agents"]
    if a["calibration"]:
        from .errors import SceneError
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
    return np.asarray(a["coefficients_mpa"], dtype=float), float(a["volume_modulus_mpa"])


def _fe_stage(scene: dict, stage: Path, comm, progress: bool) -> dict:
    from fe_models import run_pressurization
    return run_pressurization(scene, stage, comm=comm, progress=progress)


def symmetry_planes(scene: dict, x_range) -> list[tuple[int, float]]:
    """Symmetry planes (axis, position mm) across which the agents are mirrored
    (``ab_models.symmetry``): y = 0 and z = 0 for a quarter sector, the end planes
    x = x_range[0], x_range[1] with ``coupling.mirror_ends``. Empty for a full tube."""
    planes = []
    if scene["geometry"]["sector"] == "quarter":
        planes += [(1, 0.0), (2, 0.0)]
    if scene["coupling"]["mirror_ends"]:
        planes += [(0, float(x_range[0])), (0, float(x_range[1]))]
    return planes


def seed_agents(scene: dict, history) -> tuple[np.ndarray, dict]:
    """Seed the wall of the FE reference mesh with agents (paper §2.3). Returns (M,3) mm.

    With symmetry planes (`symmetry_planes`) the wall is sampled to min_distance/2 beyond
    each plane and the band within min_distance/2 of the plane is snapped onto it
    (``ab_models.symmetry.snap_to_planes``): those agents are their own mirror images, the
    band keeps the full vessel's agent count, and no agent is closer than min_distance to
    an image; snapped agents closer than PLANAR_DISTANCE x min_distance on the plane are
    thinned out (a few: those from the two sides that were nearly above each other)."""
    import ab_models
    import coupling

    a = scene["agents"]
    g = scene["geometry"]
    radius = a["radius_mm"]
    min_distance = a["min_distance_mm"] or ab_models.default_min_distance(radius, seeding=a["seeding"])
    nodes, cells = history.nodes, history.cells
    planes = symmetry_planes(scene, (nodes[:, 0].min(), nodes[:, 0].max()))
    t0 = time.perf_counter()
    if a["seeding"] == "per_cell":
        corners = nodes[cells]
        lower, upper = corners.min(axis=1), corners.max(axis=1)

        def owner(points):
            return coupling.locate(nodes, cells, points)[0]

        points, _ = ab_models.seed_per_cell(lower, upper, owner, min_distance, seed=a["seed"])
    else:
        ri, ro = g["inner_radius_mm"], g["outer_radius_mm"]
        quarter = g["sector"] == "quarter"

        def inside(points):
            r = np.hypot(points[:, 1], points[:, 2])
            ok = (r >= ri) & (r <= ro)
            if quarter:
                half = 0.5 * min_distance
                ok &= (points[:, 1] >= -half) & (points[:, 2] >= -half)
            if planes:  # the box reaches min_distance/2 beyond the planes, x only at mirrored ends
                half = 0.5 * min_distance if scene["coupling"]["mirror_ends"] else 0.0
                ok &= (points[:, 0] >= x_lo - half) & (points[:, 0] <= x_hi + half)
            return ok

        lower, upper = nodes.min(axis=0), nodes.max(axis=0)
        if planes:
            lower = lower - 0.5 * min_distance
            upper = upper + 0.5 * min_distance
            x_lo, x_hi = nodes[:, 0].min(), nodes[:, 0].max()
        points = ab_models.seed_poisson_disc(inside, lower, upper, min_distance, seed=a["seed"])
    if planes:
        from ab_models.symmetry import snap_to_planes
        points = snap_to_planes(points, planes, 0.5 * min_distance, PLANAR_DISTANCE * min_distance)
    dropped = 0
    if a["seeding"] != "per_cell":
        points, dropped = drop_outside_mesh(points, nodes, cells, radius)
    info = {"min_distance_mm": float(min_distance), "seeding": a["seeding"],
            "seed_wall_s": time.perf_counter() - t0, "seeded": int(len(points)),
            "dropped_outside_mesh": dropped}
    return points, info


def drop_outside_mesh(points: np.ndarray, nodes: np.ndarray, cells: np.ndarray, tolerance: float):
    """Points (M,3) mm without those farther than ``tolerance`` mm from every FE cell (the
    coupling's snap distance). Returns (points, number dropped).

    The annulus is sampled and relaxed, the FE wall is faceted: on a coarse mesh the sliver
    between the outer circle and the outer faces (sag R (1 - cos(pi / n_theta))) is wider
    than one agent radius, and agents there would lie outside every cell. (The sliver inside
    the faceted lumen, between the faces and the inner circle, stays empty.) On the shipped
    meshes (64 cells around: sag 0.003 mm) none is dropped."""
    import coupling
    locator = coupling.CellLocator(nodes, cells)
    cell, xi = locator.locate(points)
    if not (cell < 0).any():
        return points, 0
    cell, _, _ = locator.snap(points, cell, xi, tolerance)
    keep = cell >= 0
    return points[keep], int((~keep).sum())


def mirror_ghosts(points: np.ndarray, scene: dict, depth: float, x_range, planes=()) -> np.ndarray:
    """Mirror images (G,3) of the agents within `depth` mm of the tube's lumen, outer surface
    and ends, reflected across that surface (radially for the cylinders, in x for the ends).
    Held fixed, they form walls as dense as the tissue that keep a relaxing tissue inside the
    FE domain without a free surface. With symmetry `planes` the walls are made from the
    agents and their images across the planes (so the walls continue across a cut plane), and
    an end plane that is a symmetry plane gets no wall."""
    g = scene["geometry"]
    ri, ro = g["inner_radius_mm"], g["outer_radius_mm"]
    x0, x1 = x_range
    if planes:
        from ab_models.symmetry import image_specs
        src, sign, offset = image_specs(points, planes, depth)
        points = np.concatenate([points, sign * points[src] + offset])
    mirrored_x = {c for axis, c in planes if axis == 0}
    r = np.hypot(points[:, 1], points[:, 2])
    ghosts, sources = [], []
    for surface, near in ((ri, r < ri + depth), (ro, r > ro - depth)):
        p = points[near].copy()
        scale = (2 * surface - r[near]) / r[near]
        p[:, 1] *= scale
        p[:, 2] *= scale
        ghosts.append(p)
        sources.append(points[near])
    for plane, near in ((x0, points[:, 0] < x0 + depth), (x1, points[:, 0] > x1 - depth)):
        if float(plane) in mirrored_x:
            continue
        p = points[near].copy()
        p[:, 0] = 2 * plane - p[:, 0]
        ghosts.append(p)
        sources.append(points[near])
    ghosts = np.concatenate(ghosts)
    # an agent exactly on a surface would coincide with its own image
    keep = np.linalg.norm(ghosts - np.concatenate(sources), axis=1) > 1e-9 * depth
    return ghosts[keep]


def relax_seeded(points: np.ndarray, radius: float, scene: dict, x_range, max_iterations: int,
                 progress: bool):
    """Resolve the overlaps of a seeded tissue by Hertz repulsion alone, confined to the FE
    domain by fixed mirror-image walls (`mirror_ghosts`). Returns (points (M,3), report)."""
    import ab_models
    from ab_models.symmetry import image_depth

    planes = symmetry_planes(scene, x_range)
    walls = mirror_ghosts(points, scene, 2 * radius, x_range, planes)
    return ab_models.relax_overlaps(points, radius, walls, B=scene["agents"]["repulsion_b_mpa"],
                                    tol=scene["agents"]["seed_equilibrium_tol"],
                                    max_iterations=max_iterations, progress=progress,
                                    planes=planes, image_depth=image_depth(radius, 1.0))


def _boundary_layer(points: np.ndarray, scene: dict, depth: float) -> np.ndarray:
    """Agents (M,) bool within `depth` mm of the tube's lumen, outer surface, ends or (quarter
    sector) symmetry planes, in the reference configuration."""
    g = scene["geometry"]
    r = np.hypot(points[:, 1], points[:, 2])
    near = ((r < g["inner_radius_mm"] + depth) | (r > g["outer_radius_mm"] - depth)
            | (points[:, 0] < points[:, 0].min() + depth) | (points[:, 0] > points[:, 0].max() - depth))
    return near


def _surface_radius(r_ab: np.ndarray, r_fe: np.ndarray, fe_radius: float, mask: np.ndarray) -> float:
    """AB surface radius: FE surface radius plus the mean radial deviation of the AB surface
    agents from their FE-interpolated positions (both measured at the same material points)."""
    if not mask.any():
        return float("nan")
    return float(fe_radius + np.mean(r_ab[mask] - r_fe[mask]))


def run_scene(scene: dict, stage: Path, comm=None, progress: bool = True) -> dict:
    """Run the whole scene into `stage` (an empty folder); return the summary dict."""
    if comm is None:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
    t_start = time.perf_counter()
    items = set(scene["output"]["items"])
    fe_summary = _fe_stage(scene, stage, comm, progress)
    summary, failure = None, None
    if comm.rank == 0:
        try:
            summary = _agent_stage(scene, stage, fe_summary, items, progress)
            summary["wall_s"] = time.perf_counter() - t_start
            summary["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            if "fe_history" not in items:
                (stage / "fe_history.h5").unlink(missing_ok=True)
            if "summary" in items:
                write_json(stage / "summary.json", summary)
        except BaseException as exc:
            failure = exc
    # The other ranks wait here for rank 0's agent stage; they learn of its failure too.
    summary = comm.bcast(summary if failure is None else None, root=0)
    if failure is not None:
        raise failure
    if summary is None:
        raise SystemExit(1)  # rank 0 failed and reports the error itself
    return summary


def run_staged(scene: dict, out: Path, overwrite: bool = False, comm=None, progress: bool = True) -> dict:
    """Run the scene into a staging folder beside `out` and swap it in only when complete
    (`multiscale.outdir`); a failed run leaves `out` as it was. Returns the summary."""
    import os

    from . import outdir
    if comm is None:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
    out = Path(out).resolve()
    outdir.check_target(out, overwrite)
    token = comm.bcast(str(os.getpid()) if comm.rank == 0 else None, root=0)
    stage = outdir.staging_path(out, token)
    if comm.rank == 0:
        outdir.make_staging(out, token)
    comm.barrier()
    try:
        summary = run_scene(scene, stage, comm=comm, progress=progress)
    except BaseException:
        if comm.rank == 0:
            outdir.discard(stage)
        raise
    comm.barrier()
    if comm.rank == 0:
        outdir.commit(stage, out)
    return summary


def _agent_stage(scene: dict, stage: Path, fe_summary: dict, items: set, progress: bool) -> dict:
    import ab_models
    import coupling

    g = scene["geometry"]
    a = scene["agents"]
    c = scene["coupling"]
    history = coupling.read_fe_history(stage / "fe_history.h5")
    t0 = time.perf_counter()

    points, seed_info = seed_agents(scene, history)
    coefficients, volume_modulus = bond_parameters(scene)
    radii = np.full(len(points), a["radius_mm"])
    pre = None
    x_range = (history.nodes[:, 0].min(), history.nodes[:, 0].max())
    planes = symmetry_planes(scene, x_range)
    if a["equilibrate_seeded"]:
        points, pre = relax_seeded(points, a["radius_mm"], scene, x_range, c["max_iterations"], progress)
        points, dropped = drop_outside_mesh(points, history.nodes, history.cells, a["radius_mm"])
        seed_info["dropped_outside_mesh"] += dropped
        radii = np.full(len(points), a["radius_mm"])
    # Bonds on the relaxed tissue: with rest_length "initial" the reference state carries no
    # bond pre-tension; with "contact" every bond longer than R_i + R_j pulls from the start,
    # and the tissue is equilibrated once more with its surface layer held in place.
    if planes:
        from ab_models.symmetry import image_depth, make_mirrored_tissue
        tissue = make_mirrored_tissue(points, radii, planes, image_depth(a["radius_mm"], a["bond_cutoff"]),
                                      cutoff=a["bond_cutoff"], rest_length=a["rest_length"])
    else:
        tissue = ab_models.make_tissue(points, radii, cutoff=a["bond_cutoff"], rest_length=a["rest_length"])
    n_real = tissue.n_real
    # the volumetric term's energy scale: the reference wall volume per agent (plane agents
    # count by their share of the domain, ab_models.symmetry.agent_share)
    from ab_models.symmetry import agent_share
    agent_volume = wall_volume(scene) / float(agent_share(tissue).sum())
    field = ab_models.ForceField(coefficients, B=a["repulsion_b_mpa"], rest_length=a["rest_length"],
                                 bond_compression=a["bond_compression"], volume_modulus=volume_modulus,
                                 agent_volume=agent_volume)
    if a["equilibrate_seeded"] and a["rest_length"] == "contact":
        held = tissue.mobile.copy()  # images and on-plane axes stay immobile
        tissue.mobile[:n_real] &= ~_boundary_layer(tissue.positions[:n_real], scene, 2 * a["radius_mm"])[:, None]
        pre = ab_models.equilibrate(tissue, field, tol=a["seed_equilibrium_tol"],
                                    max_iterations=c["max_iterations"], progress=progress)
        tissue.mobile[:] = held
        tissue.reference[:] = tissue.positions
    # Agents seeded in the true annulus lie up to a few um outside the faceted FE walls, and
    # equilibration may push surface agents out by a fraction of a radius: both are snapped
    # onto the nearest cell within one agent radius (coupling's documented policy).
    operator = coupling.build_interpolation(history.nodes, history.cells, tissue.reference[:n_real],
                                            snap_tolerance=a["radius_mm"])
    drive = coupling.drive_tissue(
        tissue, field, history, operator, ends=scene["loading"]["ends"],
        inner_radius=g["inner_radius_mm"], length=g["length_mm"],
        lumen_depth=c["lumen_depth_mm"] or None, substeps=c["substeps"],
        relax_iterations=c["relax_iterations"], tol=c["equilibrium_tol"],
        max_iterations=c["max_iterations"], progress=progress, mirror_ends=c["mirror_ends"])
    images = tissue.images.count if tissue.images is not None else 0
    from ab_models.symmetry import real_agents
    mirrored = tissue  # real agents + images: forces and virial of the real agents include the image bonds
    tissue = real_agents(mirrored)  # radii, bins, counts and files: the real agents only

    # Radii: the AB surfaces against the FE ones at the same material points.
    final_fe = tissue.reference + operator.apply(history.displacement[-1])
    r_fe = np.hypot(final_fe[:, 1], final_fe[:, 2])
    r_ab = np.hypot(tissue.positions[:, 1], tissue.positions[:, 2])
    r_ref = np.hypot(tissue.reference[:, 1], tissue.reference[:, 2])
    depth = 2 * a["radius_mm"]
    fe_inner = float(history.inner_radius[-1])
    fe_outer = float(history.outer_radius[-1])
    radii = {
        "fe_inner": fe_inner, "fe_outer": fe_outer,
        "ab_inner": _surface_radius(r_ab, r_fe, fe_inner, r_ref < g["inner_radius_mm"] + depth),
        "ab_outer": _surface_radius(r_ab, r_fe, fe_outer, r_ref > g["outer_radius_mm"] - depth),
    }
    ab_wall = time.perf_counter() - t0

    summary = {
        "scene": scene.get("name", "unnamed"),
        "package_version": __version__,
        "geometry": {"length_mm": g["length_mm"], "inner_radius_mm": g["inner_radius_mm"],
                     "outer_radius_mm": g["outer_radius_mm"], "sector": g["sector"]},
        "material": fe_summary["material"],
        "fe": fe_summary["fe"],
        "ab": {"agents": int(tissue.n_agents), "bonds": int(tissue.n_bonds), "images": int(images),
               "image_bonds": int(mirrored.n_bonds - tissue.n_bonds),
               "symmetry_planes": [[int(ax), float(pos)] for ax, pos in planes],
               "inner_radius_mm": radii["ab_inner"], "outer_radius_mm": radii["ab_outer"],
               "wall_s": ab_wall, **seed_info,
               "bond_coefficients_mpa": [float(v) for v in coefficients],
               "volume_modulus_mpa": volume_modulus, "agent_volume_mm3": agent_volume,
               "pre_equilibration": _report_dict(pre), "drive": _report_dict(drive)},
    }

    if items & {"virial", "bins", "table", "heatmaps", "agents_vtp"}:
        ta = time.perf_counter()
        # An agent on a symmetry plane is half inside the domain (a quarter on two planes):
        # it counts so in the volume per agent and in the bin averages.
        from ab_models.symmetry import agent_share
        share = agent_share(mirrored)
        volume = None
        if scene["analysis"]["stress_volume"] == "tissue":
            volume = _deformed_wall_volume(history, scene) / float(share.sum())
        virial = ab_models.tissue_virial_stress(mirrored, field, volume=volume)[:tissue.n_agents]
        ab_cyl = cylindrical_components(tissue.positions, virial)
        fe_cyl = np.asarray(history.cell_stress_cylindrical)
        fe_pts = np.asarray(history.cell_centre_deformed)
        deformed_nodes = history.nodes + history.displacement[-1]
        r_nodes = np.hypot(deformed_nodes[:, 1], deformed_nodes[:, 2])
        grid = BinGrid.covering((deformed_nodes[:, 0].min(), deformed_nodes[:, 0].max()),
                                (r_nodes.min(), r_nodes.max()), scene["analysis"]["bin_mm"])
        fe_mean, fe_count = grid.average(fe_pts, fe_cyl)
        ab_mean, ab_count = grid.average(tissue.positions, ab_cyl, weights=share)
        stress = compare_bins(fe_mean, ab_mean, fe_count, ab_count,
                              scene["analysis"]["min_bin_count"])
        summary["stress"] = stress
        summary["ab"]["stress_volume"] = scene["analysis"]["stress_volume"]
        ends = scene["loading"]["ends"]
        if "bins" in items:
            write_bins_csv(stage / "bins.csv", grid, fe_mean, fe_count, ab_mean, ab_count)
        if "table" in items:
            write_text(stage / "table.md", table_markdown(stress, radii, ends))
        if "heatmaps" in items:
            write_heatmaps(stage / "heatmaps.png", grid, fe_mean, ab_mean,
                           f"Binned intramural stress (MPa), {scene.get('name')}, ends {ends}")
        if "agents_vtp" in items:
            data = {f"{n}_stress_mpa": ab_cyl[:, k] for k, n in enumerate(COMPONENTS)}
            data["pressure_mpa"] = ab_models.virial_pressure(virial)
            data["displacement_mm"] = tissue.positions - tissue.reference
            ab_models.write_vtp(stage / "agents.vtp", tissue, data)
        summary["analysis_wall_s"] = time.perf_counter() - ta
    if "agents_h5" in items:
        ab_models.save_tissue(stage / "agents.h5", tissue)
    return summary


def _deformed_wall_volume(history, scene: dict) -> float:
    """Deformed wall volume (mm^3) from the FE surfaces' radii and the deformed length."""
    deformed = history.nodes + history.displacement[-1]
    length = float(deformed[:, 0].max() - deformed[:, 0].min())
    v = math.pi * (history.outer_radius[-1] ** 2 - history.inner_radius[-1] ** 2) * length
    return v / 4 if scene["geometry"]["sector"] == "quarter" else v


def _report_dict(report) -> dict | None:
    if report is None:
        return None
    if isinstance(report, dict):
        return {k: v for k, v in report.items() if isinstance(v, (int, float, str, bool, list, dict))}
    from dataclasses import asdict, is_dataclass
    if is_dataclass(report):
        return _report_dict(asdict(report))
    return {"repr": repr(report)}
