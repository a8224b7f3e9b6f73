"""Where the agents' stress error lives: bias and noise per component, per radial layer,
relaxed against affine, shipped calibration against the per-scene one.

    python -m multiscale.experiments.error_attribution [--scene default] [--ends fixed]
        [--radii 0.06,0.045,0.03,0.0225] [--seeds 0,1] [--calibrations media_paper_bonds,auto]
        [--stem error_attribution]

The FE pressurisation runs once; every case (agent radius x seed x calibration) seeds, bonds,
drives and relaxes the agents on that FE history as `multiscale run` does
(``multiscale.pipeline``'s stages). Per case and component, over the bins the FE and AB share:

* the binned inaccuracies of the report (average and robust, %);
* ``affine``: the same with every agent put on its FE-interpolated position (no relaxation):
  the network's stress for the FE's own kinematics, so relaxed - affine is what the
  non-affine relaxation changes; ``nonaffine_rms_r``: RMS distance of the relaxed agents from
  those positions, in agent radii;
* per radial row of bins PROFILE_BIN_FRACTION x analysis.bin_mm high (lumen row first): the mean
  signed relative error (AB - FE) / |FE| over the row's bins.

Per radius and calibration over the seeds: ``bias_pct`` (mean over bins of the seed-mean
signed relative error), ``abs_bias_pct`` (mean over bins of its magnitude) and ``noise_pct``
(mean over bins of the scatter, standard deviation over seeds of AB / |FE|). Writes
results/STEM.json and results/STEM.md.
"""
from __future__ import annotations

import argparse
import sys
import shutil
import tempfile
import time
from pathlib import Path

import ab_models
import coupling
import numpy as np
from ab_models import symmetry
from coupling.cylindrical import cylindrical_components
from mpi4py import MPI

from multiscale import measures, pipeline
from multiscale.atomic import write_json_and_markdown
from multiscale.binning import COMPONENTS, BinGrid, compare_bins
from multiscale.geometry import geometry_from_scene
from multiscale.scene import load_scene

RESULTS = Path(__file__).resolve().parents[2] / "results"
#: the radial profile's bins, a fraction of analysis.bin_mm (finer rows through the wall)
PROFILE_BIN_FRACTION = 0.5


def binned(scene, geometry, history, tissue, field, nlist, positions, held=None):
    """(FE bin means (X,R,3), AB bin means, mask of shared bins, compare_bins dict, radial
    profile on the finer bins) of the virial stress of the real agents with the (mirrored)
    tissue at ``positions`` (as a run measures it: `measures.agent_virial`, with the
    boundary term of the ``held`` agents)."""
    saved = tissue.positions.copy()
    tissue.positions[...] = positions
    tissue.invalidate()
    share = symmetry.agent_share(tissue)
    virial = measures.agent_virial(scene, geometry, history, tissue, field, None, held)[:tissue.n_real]
    real = positions[:tissue.n_real]
    ab_cyl = cylindrical_components(real, virial)
    nodes = history.nodes + history.displacement[-1]
    r_nodes = np.hypot(nodes[:, 1], nodes[:, 2])
    n = scene["analysis"]["min_bin_count"]
    out = []
    for size in (scene["analysis"]["bin_mm"], PROFILE_BIN_FRACTION * scene["analysis"]["bin_mm"]):
        grid = BinGrid.covering((nodes[:, 0].min(), nodes[:, 0].max()), (r_nodes.min(), r_nodes.max()), size)
        fe_mean, fe_count = grid.average(np.asarray(history.centre_deformed), np.asarray(history.stress_cylindrical))
        ab_mean, ab_count = grid.average(real, ab_cyl, weights=share[:tissue.n_real])
        out.append((fe_mean, ab_mean, (fe_count >= n) & (ab_count >= n)))
        if len(out) == 1:
            stress = compare_bins(fe_mean, ab_mean, fe_count, ab_count, n)
    tissue.positions[...] = saved
    tissue.invalidate()
    return out[0][0], out[0][1], out[0][2], stress, radial_profile(*out[1])


def radial_profile(fe_mean, ab_mean, mask):
    """Per radial bin row (inner first) and component: mean signed relative error, %."""
    rel = (ab_mean - fe_mean) / np.where(np.abs(fe_mean) > 0, np.abs(fe_mean), np.nan)
    rows = []
    for j in range(fe_mean.shape[1]):
        m = mask[:, j]
        rows.append([float(100 * np.nanmean(rel[m, j, c])) if m.any() else float("nan") for c in range(3)])
    return rows


def run_case(scene, history, progress=False):
    """Seed, bond, drive and relax the scene's agents on ``history``; the case's record and
    its bin arrays (FE, AB, mask)."""
    t0 = time.perf_counter()
    geometry = geometry_from_scene(scene, (history.nodes[:, 0].min(), history.nodes[:, 0].max()))
    planes = geometry.symmetry_planes(scene["coupling"]["mirror_ends"])
    seeded = pipeline.relax(scene, geometry, planes, history, pipeline.seed(scene, geometry, planes, history),
                            progress)
    bonded = pipeline.bond(scene, geometry, planes, seeded, progress, history)
    operator = pipeline.locate(scene, history, bonded)
    driven = pipeline.drive(scene, geometry, history, bonded, operator, progress)
    t = driven.tissue
    ab_s = time.perf_counter() - t0
    held = pipeline.held_boundary(scene, geometry, history, driven)
    fe_mean, ab_mean, mask, stress, profile = binned(scene, geometry, history, t, driven.field, driven.nlist,
                                                     t.positions, held)
    affine = t.positions.copy()
    n = t.n_real
    affine[:n] = t.reference[:n] + operator.apply(history.displacement[-1])
    if t.images is not None and len(affine) > n:
        im = t.images
        affine[n:] = im.sign * affine[im.src] + im.offset
    _, _, _, stress_aff, profile_aff = binned(scene, geometry, history, t, driven.field, driven.nlist, affine,
                                              held)
    dev = np.linalg.norm(t.positions[:n] - affine[:n], axis=1) / scene["agents"]["radius_mm"]
    real = symmetry.real_agents(t)
    radii = measures.surface_radii(scene, geometry, history, real, operator)
    record = {"agents": int(n), "ab_wall_s": ab_s, "stress": stress, "affine_stress": stress_aff,
              "nonaffine_rms_r": float(np.sqrt(np.mean(dev ** 2))), "nonaffine_mean_r": float(dev.mean()),
              "radial_profile_pct": profile, "affine_radial_profile_pct": profile_aff,
              "outer_radius_err_mm": radii["ab_outer"] - radii["fe_outer"],
              "coefficients_mpa": np.asarray(bonded.coefficients).ravel().tolist(),
              "volume_modulus_mpa": bonded.volume_modulus}
    return record, (fe_mean, ab_mean, mask)


def bias_noise(bins):
    """Per component over the seeds of one setting: bias_pct, abs_bias_pct, noise_pct."""
    fe = bins[0][0]
    mask = np.logical_and.reduce([b[2] for b in bins])
    ab = np.stack([b[1] for b in bins])  # (S, X, R, 3)
    scale = np.abs(fe)
    out = {}
    for c, name in enumerate(COMPONENTS):
        m = mask & (scale[..., c] > 0)
        rel = (ab[..., c] - fe[..., c]) / np.where(m, scale[..., c], 1.0)
        mean_rel = rel.mean(axis=0)[m]
        noise = ab[..., c].std(axis=0)[m] / scale[..., c][m] if len(bins) > 1 else np.zeros(m.sum())
        out[name] = {"bias_pct": float(100 * mean_rel.mean()), "abs_bias_pct": float(100 * np.abs(mean_rel).mean()),
                     "noise_pct": float(100 * noise.mean()), "bins": int(m.sum())}
    return out


def markdown(data):
    """results/STEM.md: the cases, bias and noise per setting, the radial profiles."""
    lines = [f"# Where the agents' stress error lives ({data['scene']}, ends {data['ends']})", "",
             "Binned inaccuracy against the FE, average (robust) %, relaxed agents and the same agents on "
             "their FE-interpolated (affine) positions; non-affine displacement RMS in agent radii; AB outer "
             "radius minus FE's. Command: `" + data["command"] + "`.", "",
             "| radius mm | seed | calibration | agents | circ. | radial | axial | affine circ. | affine radial "
             "| affine axial | non-affine RMS (r) | outer err mm | AB s |", "|" + "---|" * 13]
    for c in data["cases"]:
        s, a = c["stress"], c["affine_stress"]
        cells = [f"{s[k]['average_inaccuracy_pct']:.1f} ({s[k]['robust_inaccuracy_pct']:.1f})" for k in COMPONENTS]
        cells += [f"{a[k]['average_inaccuracy_pct']:.1f}" for k in COMPONENTS]
        lines.append(f"| {c['radius_mm']} | {c['seed']} | {c['calibration']} | {c['agents']:,} | " + " | ".join(cells)
                     + f" | {c['nonaffine_rms_r']:.3f} | {c['outer_radius_err_mm']:+.4f} | {c['ab_wall_s']:.0f} |")
    lines += ["", "Bias (mean over bins of the seed-mean signed relative error (AB - FE) / |FE|: "
              "negative = AB lower; for the compressive radial stress positive = AB carries less), its magnitude, and "
              "noise (mean over bins of the standard deviation over seeds of AB / |FE|), %:", "",
              "| radius mm | calibration | seeds | " + " | ".join(f"{k} bias / abs bias / noise" for k in COMPONENTS)
              + " |", "|" + "---|" * 6]
    for s in data["settings"]:
        cells = [f"{s[k]['bias_pct']:+.1f} / {s[k]['abs_bias_pct']:.1f} / {s[k]['noise_pct']:.1f}" for k in COMPONENTS]
        lines.append(f"| {s['radius_mm']} | {s['calibration']} | {s['seeds']} | " + " | ".join(cells) + " |")
    lines += ["", f"Signed relative error (AB - FE) / |FE| per radial row of bins {data['profile_bin_mm']} mm "
              "high (lumen row first), %, first seed (relaxed; affine in brackets):", ""]
    for c in data["cases"]:
        if c["seed"] != data["seeds"][0]:
            continue
        prof, aff = c["radial_profile_pct"], c["affine_radial_profile_pct"]
        lines.append(f"* r = {c['radius_mm']} mm, {c['calibration']}: " + "; ".join(
            f"{k}: " + ", ".join(f"{p[i]:+.0f} ({q[i]:+.0f})" for p, q in zip(prof, aff))
            for i, k in enumerate(COMPONENTS)))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m multiscale.experiments.error_attribution",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="default")
    ap.add_argument("--ends", default="fixed", choices=("fixed", "free"))
    ap.add_argument("--radii", default="0.06,0.045,0.03,0.0225")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--calibrations", default="media_paper_bonds,auto")
    ap.add_argument("--set", action="append", default=[], help="further scene overrides SECTION.KEY=VALUE")
    ap.add_argument("--stem", default="error_attribution")
    ap.add_argument("--results", default=str(RESULTS), help="folder of STEM.json and STEM.md")
    ap.add_argument("--fe-history", default="", help="FE history file: read if it exists, else written "
                    "there by this run's FE (the same scene and ends)")
    args = ap.parse_args(argv)
    radii = [float(r) for r in args.radii.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    calibrations = args.calibrations.split(",")
    base = [f"loading.ends={args.ends}"] + args.set
    data = {"scene": args.scene, "ends": args.ends, "seeds": seeds, "overrides": base, "cases": [], "settings": [],
            "command": "python -m multiscale.experiments.error_attribution " + " ".join(sys.argv[1:] if argv is None else argv)}
    data["profile_bin_mm"] = PROFILE_BIN_FRACTION * load_scene(args.scene, base)["analysis"]["bin_mm"]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        history_path = Path(args.fe_history) if args.fe_history else None
        if history_path is None or not history_path.is_file():
            fe = pipeline.run_fe(load_scene(args.scene, base), Path(tmp), MPI.COMM_WORLD, progress=False)
            if history_path is not None:
                shutil.copyfile(fe.history_path, history_path)
            history_path = fe.history_path
        history = coupling.read_fe_history(history_path)
        data["fe_wall_s"] = time.perf_counter() - t0
        for r in radii:
            for cal in calibrations:
                bins = []
                for s in seeds:
                    scene = load_scene(args.scene, base + [f"agents.radius_mm={r}", f"agents.seed={s}",
                                                           f"agents.calibration={cal}"])
                    rec, b = run_case(scene, history)
                    rec.update(radius_mm=r, seed=s, calibration=cal)
                    data["cases"].append(rec)
                    bins.append(b)
                    print(f"r {r} seed {s} {cal}: " + ", ".join(
                        f"{k} {rec['stress'][k]['average_inaccuracy_pct']:.1f} %" for k in COMPONENTS)
                        + f" (affine circ. {rec['affine_stress']['circumferential']['average_inaccuracy_pct']:.1f} %)",
                        flush=True)
                data["settings"].append({"radius_mm": r, "calibration": cal, "seeds": len(seeds), **bias_noise(bins)})
                write_json_and_markdown(args.results, args.stem, data, markdown(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
