"""Is the calibration block the vessel's material? Agent density and stiffness of the block
sampled within its own faces against the block cut from a larger sample, as the vessel is.

    python -m multiscale.experiments.block_sampling [--radius 0.045] [--scene default]

The vessel's wall is cut from a Poisson-disc sample of its bounding box (`pipeline.seed`),
then relaxed inside mirror walls. A block sampled within its own faces packs the faces more
densely (no sample point competes from outside), and the relaxation pushes those agents into
the interior. For each sampling this measures the volume per agent (in R^3; whole block and
its interior, 5 R from every face), bonds per agent, and the plane-strain stress of the block
(`ab_models.calibration.run_uniaxial`) with the shipped bond law against the FE media's
incompressible plane-strain target; and the same volumes per agent through the vessel's wall
(ten radial shells, the end 0.5 mm excluded). Writes results/block_sampling.json and .md.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import ab_models
import coupling
import numpy as np
from ab_models import calibration
from ab_models.preparation import box_mirror_walls, relax_overlaps
from ab_models.seeding import seed_poisson_disc
from mpi4py import MPI

from multiscale import pipeline
from multiscale.atomic import write_json_and_markdown
from multiscale.bond_parameters import AUTO_BLOCK_RADII, bond_calibration_path
from multiscale.geometry import geometry_from_scene
from multiscale.scene import load_scene

RESULTS = Path(__file__).resolve().parents[2] / "results"
STRETCHES = (1.0, 1.05, 1.1, 1.15)


def bounded_block(size, radius, distance, seed=0):
    """The block as `make_block` sampled it before: the sample bounded by the block's faces
    (``seed_poisson_disc`` without an inside-test), relaxed in mirror walls, bonded."""
    p = seed_poisson_disc(None, [0, 0, 0], size, distance, seed=seed)
    p, _ = relax_overlaps(p, radius, box_mirror_walls(p, [0, 0, 0], size, 2 * radius))
    return _gripped(ab_models.make_tissue(p, radius, cutoff=1.5, rest_length="initial"), size, radius)


def _gripped(t, size, radius, grip=2.0):
    x = t.positions[:, 0]
    left, right = x < grip * radius, x > size[0] - grip * radius
    mid = ~(left | right)
    return calibration.UniaxialBlock(t, left, right, mid, float(size[1] * size[2]), float(t.positions[mid, 1].std()),
                                     float(t.positions[mid, 2].std()), t.positions.copy(), float(size[0] * size[2]))


def block_record(block, size, radius, law):
    """Volumes per agent (R^3), bonds per agent and the plane-strain curve of ``block``."""
    t = block.tissue
    p = t.positions
    interior = np.all((p > 5 * radius) & (p < size - 5 * radius), axis=1)
    volume = float(np.prod(size)) / t.n_agents
    field = ab_models.ForceField(law["coefficients_mpa"], B=law["B_mpa"], rest_length="initial",
                                 bond_compression=law["bond_compression"], volume_modulus=law["volume_modulus_mpa"],
                                 agent_volume=volume)
    res = calibration.run_uniaxial(block, field, STRETCHES, tol=1e-4, mode="plane_strain")
    target = calibration.plane_strain_cauchy_stress(law["target"]["C_i0_mpa"], np.array(STRETCHES))
    return {"agents": int(t.n_agents), "volume_per_agent_r3": volume / radius ** 3,
            "interior_volume_per_agent_r3": float(np.prod(size - 10 * radius) / interior.sum() / radius ** 3),
            "bonds_per_agent": 2.0 * t.n_bonds / t.n_agents, "stretch": list(STRETCHES),
            "stress_mpa": res["stress_mpa"], "target_mpa": target.tolist(),
            "relative_error_pct": [float(100 * (s / q - 1)) for s, q in zip(res["stress_mpa"][1:], target[1:])]}


def vessel_shells(scene, history, shells=10):
    """Volume per agent (R^3) and bonds per agent in ``shells`` radial shells of the
    seeded, relaxed and bonded wall (the 0.5 mm at each end left out)."""
    r = scene["agents"]["radius_mm"]
    geometry = geometry_from_scene(scene, (history.nodes[:, 0].min(), history.nodes[:, 0].max()))
    seeded = pipeline.relax(scene, geometry, [], history, pipeline.seed(scene, geometry, [], history), False)
    p = seeded.points
    t = ab_models.make_tissue(p, r, cutoff=scene["agents"]["bond_cutoff"], rest_length="initial")
    bonds = np.diff(t.bond_ptr)
    pos = t.positions
    rr, x = np.hypot(pos[:, 1], pos[:, 2]), pos[:, 0]
    g = scene["geometry"]
    ri, ro, length = g["inner_radius_mm"], g["outer_radius_mm"], g["length_mm"]
    h = (ro - ri) / shells
    rows = []
    for k in range(shells):
        m = (rr >= ri + k * h) & (rr < ri + (k + 1) * h) & (x > 0.5) & (x < length - 0.5)
        v = np.pi * ((ri + (k + 1) * h) ** 2 - (ri + k * h) ** 2) * (length - 1.0)
        rows.append({"r_mm": [ri + k * h, ri + (k + 1) * h], "volume_per_agent_r3": float(v / m.sum() / r ** 3),
                     "bonds_per_agent": float(bonds[m].mean())})
    return {"agents": int(len(p)), "volume_per_agent_r3": geometry.wall_volume() / len(p) / r ** 3, "shells": rows}


def markdown(d):
    lines = ["# The calibration block against the vessel's wall: agent density and stiffness", "",
             f"Command: `{d['command']}`. Agents of radius {d['radius_mm']} mm; block "
             f"{' x '.join(f'{s:g}' for s in d['block_radii'])} radii; bond law `{d['law']}` "
             f"(c1 {d['c1_mpa']:.4f} MPa, K {d['volume_modulus_mpa']:g} MPa); volumes per agent in R^3 "
             "(lower = denser).", "",
             "| sample | agents | volume / agent | interior | bonds / agent | plane-strain stress vs target at "
             + ", ".join(f"{s:g}" for s in STRETCHES[1:]) + " |", "|---|---|---|---|---|---|"]
    for key, label in (("bounded", "block sampled within its faces"), ("cut", "block cut from a larger sample")):
        b = d[key]
        lines.append(f"| {label} | {b['agents']:,} | {b['volume_per_agent_r3']:.2f} | "
                     f"{b['interior_volume_per_agent_r3']:.2f} | {b['bonds_per_agent']:.2f} | "
                     + ", ".join(f"{e:+.1f} %" for e in b["relative_error_pct"]) + " |")
    v = d["vessel"]
    lines += ["", f"The vessel's wall (scene `{d['scene']}`, {v['agents']:,} agents): volume per agent "
              f"{v['volume_per_agent_r3']:.2f} R^3 over the wall; per radial shell, lumen first:", "",
              "| shell r (mm) | volume / agent | bonds / agent |", "|---|---|---|"]
    for s in v["shells"]:
        lines.append(f"| {s['r_mm'][0]:.3f}-{s['r_mm'][1]:.3f} | {s['volume_per_agent_r3']:.2f} | "
                     f"{s['bonds_per_agent']:.2f} |")
    b, c = d["bounded"], d["cut"]
    lines += ["", "The block sampled within its faces is "
              f"{100 * (1 - b['volume_per_agent_r3'] / c['volume_per_agent_r3']):.1f} % denser than the cut one "
              f"({100 * (1 - b['interior_volume_per_agent_r3'] / c['interior_volume_per_agent_r3']):.1f} % in the "
              "interior) and its plane-strain stress with the same bond law is "
              f"{100 * (b['stress_mpa'][2] / c['stress_mpa'][2] - 1):+.1f} % at stretch 1.1; the cut block has the "
              "vessel's density. A bond law fitted on the bounded block is too soft in the vessel by about that "
              "much: `make_block` now cuts the block from a larger sample.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m multiscale.experiments.block_sampling", description=__doc__.split("\n")[0])
    ap.add_argument("--radius", type=float, default=0.045)
    ap.add_argument("--scene", default="default")
    ap.add_argument("--law", default="media_paper_bonds", help="shipped bond calibration whose law is tested")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    r = args.radius
    scene = load_scene(args.scene, [f"agents.radius_mm={r}"])
    law = __import__("json").loads(bond_calibration_path(args.law).read_text())
    size = np.asarray(AUTO_BLOCK_RADII) * r
    distance = pipeline.min_distance(scene)
    data = {"command": "python -m multiscale.experiments.block_sampling " + " ".join(sys.argv[1:] if argv is None else argv),
            "radius_mm": r, "scene": args.scene, "block_radii": list(AUTO_BLOCK_RADII), "law": args.law,
            "c1_mpa": law["coefficients_mpa"][0], "volume_modulus_mpa": law["volume_modulus_mpa"]}
    data["bounded"] = block_record(bounded_block(size, r, distance), size, r, law)
    data["cut"] = block_record(calibration.make_block(size, r, distance, 1.5, 0, rest_length="initial"), size, r, law)
    with tempfile.TemporaryDirectory() as tmp:
        fe = pipeline.run_fe(load_scene(args.scene, [f"agents.radius_mm={r}"]), Path(tmp), MPI.COMM_WORLD, progress=False)
        data["vessel"] = vessel_shells(scene, coupling.read_fe_history(fe.history_path))
    write_json_and_markdown(args.results, "block_sampling", data, markdown(data))
    print(markdown(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
