"""Equal answers of the two agent backends (agents.backend "numba" and "lammps").

For each scene and end condition, two comparisons of the binned virial stresses (MPa per
(x, r) bin, circumferential / radial / axial) and the AB surface radii (mm):

* "pipeline": the whole run (`multiscale.pipeline.run_scene`) with each backend, LAMMPS on
  1 and 2 ranks. Each backend relaxes the seeded points itself, so the bonded tissues differ
  (different FIRE paths to different jammed packings; the bond set follows them);
* "same tissue": the seeding, relaxation and bonding of the Numba path once, then the drive,
  lumen/end fixing, equilibration and virial (`pipeline.drive` + `measure` against
  `lammps_stage.drive` + `measure`) from that one bonded tissue: what the backends compute
  differently, with the topology fixed.

Per component: the largest |difference| over the bins holding agents, divided by the largest
|Numba stress| of that component over the bins ("rel_to_max"), and the largest per-bin
relative difference over the bins whose |stress| is at least 10 % of that maximum
("per_bin_rel"). Calibration: media_paper_bonds_pair (the pair model), or --calibration
(media_paper_bonds: the volumetric term too). Writes results/lammps_equality.{json,md}. Run:

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 nice -n 5 \\
        .venv/bin/python -m multiscale.experiments.lammps_equality [--scenes coarse] [--ends fixed free]
    (then, added to the same files: the default scene's same-tissue comparison,
     ... lammps_equality --scenes default --ends fixed --skip-pipeline --merge, and coarse
     with the volumetric term, ... lammps_equality --calibration media_paper_bonds --merge)
"""
from __future__ import annotations

import argparse
import copy
import json
import platform
import tempfile
import time
from pathlib import Path

import coupling
import numpy as np

from multiscale import lammps_stage, pipeline
from multiscale.atomic import write_json, write_text
from multiscale.geometry import geometry_from_scene
from multiscale.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]
CALIBRATION = "media_paper_bonds_pair"
COMPONENTS = ("circumferential", "radial", "axial")
ITEMS = ["summary", "bins"]


def scene_for(name: str, ends: str, backend: str, ranks: int = 1, overrides=()) -> dict:
    """The scene ``name`` with the pair calibration CALIBRATION (an ``agents.calibration=``
    in ``overrides`` replaces it), ``ends``, the backend and its ranks, output.items ITEMS
    and further ``--set`` style ``overrides``."""
    return load_scene(name, [f'agents.calibration="{CALIBRATION}"', f'loading.ends="{ends}"',
                             f'agents.backend="{backend}"', f"agents.lammps_ranks={ranks}",
                             f"output.items={json.dumps(ITEMS)}", *overrides])


def ab_bins(measured) -> np.ndarray:
    """(3, bins) AB mean stresses (MPa) of the wall's bins (NaN where no agent)."""
    return np.concatenate([np.asarray(lb.ab_mean, float).reshape(3, -1) for lb in measured.layers], axis=1)


def read_bins(folder: Path) -> np.ndarray:
    data = np.genfromtxt(folder / "bins.csv", delimiter=",", names=True)
    return np.stack([data[f"ab_{c}_mpa"] for c in COMPONENTS])


def differences(ref: np.ndarray, other: np.ndarray) -> dict:
    """Per component: rel_to_max, per_bin_rel (see the module docstring), bins compared."""
    out = {}
    for k, c in enumerate(COMPONENTS):
        a, b = ref[k], other[k]
        ok = np.isfinite(a) & np.isfinite(b)
        scale = float(np.max(np.abs(a[ok]), initial=0.0))
        d = np.abs(a[ok] - b[ok])
        big = np.abs(a[ok]) >= 0.1 * scale
        out[c] = {"rel_to_max": float(d.max(initial=0.0) / scale) if scale else float("nan"),
                  "per_bin_rel": float(np.max(d[big] / np.abs(a[ok][big]), initial=0.0)),
                  "bins": int(ok.sum()), "bins_only_one": int((np.isfinite(a) ^ np.isfinite(b)).sum())}
    return out


def pipeline_run(name: str, ends: str, backend: str, ranks: int, overrides=()) -> dict:
    """One whole run (`pipeline.run_scene`): its AB bins (3, bins) MPa, radii, counts."""
    scene = scene_for(name, ends, backend, ranks, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = pipeline.run_scene(scene, Path(tmp), progress=False)
        bins = read_bins(Path(tmp))
    ab = summary["ab"]
    return {"bins": bins, "inner_mm": ab["inner_radius_mm"], "outer_mm": ab["outer_radius_mm"],
            "agents": ab["agents"], "bonds": ab["bonds"], "wall_s": time.perf_counter() - t0,
            "lammps": ab.get("lammps")}


def same_tissue_runs(name: str, ends: str, ranks_list=(1, 2), overrides=()) -> dict:
    """One Numba-seeded, relaxed and bonded tissue driven by both backends (keys numba,
    lammpsK): AB bins (3, bins) MPa, radii, counts, the final equilibration's report."""
    scene = scene_for(name, ends, "numba", 1, overrides)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp)
        fe = pipeline.run_fe(scene, stage, pipeline.MPI.COMM_WORLD, False)
        history = coupling.read_fe_history(fe.history_path)
        geometry = geometry_from_scene(scene, (history.nodes[:, 0].min(), history.nodes[:, 0].max()))
        planes = geometry.symmetry_planes(False)
        seeded = pipeline.relax(scene, geometry, planes, history, pipeline.seed(scene, geometry, planes, history),
                                False)
        bonded0 = pipeline.bond(scene, geometry, planes, seeded, False, history)
        operator = pipeline.locate(scene, history, bonded0)
        runs = [("numba", 1)] + [("lammps", k) for k in ranks_list]
        for backend, ranks in runs:
            sc = scene_for(name, ends, backend, ranks, overrides)
            bonded = copy.deepcopy(bonded0)
            t0 = time.perf_counter()
            if backend == "numba":
                driven = pipeline.drive(sc, geometry, history, bonded, operator, False)
                virial = None
            else:
                driven, virial, _ = lammps_stage.drive(sc, geometry, history, bonded, operator, stage)
            m = pipeline.measure(sc, geometry, history, driven, t0, analysis=True, virial=virial)
            out[f"{backend}{ranks if backend == 'lammps' else ''}"] = {
                "bins": ab_bins(m), "inner_mm": m.radii["ab_inner"], "outer_mm": m.radii["ab_outer"],
                "agents": int(m.tissue.n_agents), "bonds": int(m.tissue.n_bonds),
                "wall_s": time.perf_counter() - t0,
                "equilibration": driven.report.equilibration}
    return out


def compare(runs: dict) -> dict:
    """numba vs lammps1, numba vs lammps2, lammps1 vs lammps2, numba vs numba_seed1 (the
    Numba run with agents.seed = 1: the spread between two seedings)."""
    pairs = [("numba", "lammps1"), ("numba", "lammps2"), ("lammps1", "lammps2"), ("numba", "numba_seed1")]
    res = {}
    for a, b in pairs:
        if a in runs and b in runs:
            ra, rb = runs[a], runs[b]
            same_shape = ra["bins"].shape == rb["bins"].shape
            res[f"{a}_vs_{b}"] = {
                "stress": differences(ra["bins"], rb["bins"]) if same_shape else None,
                "inner_radius_diff_mm": abs(ra["inner_mm"] - rb["inner_mm"]),
                "outer_radius_diff_mm": abs(ra["outer_mm"] - rb["outer_mm"])}
    return res


def markdown(result: dict) -> str:
    lines = ["# Numba and LAMMPS agent backends: equal answers?", "",
             f"Written by `multiscale/experiments/lammps_equality.py` ({result['utc']}, {result['host']}). "
             f"Calibration `{CALIBRATION}` (the pair model) unless the case names another (`media_paper_bonds`: "
             "with the volumetric term, K = 1 MPa, in LAMMPS by `fix external`). Targets: per-bin stresses "
             "<= 0.5 %, radii <= 1e-4 mm, 1 vs 2 ranks 1e-8.", "",
             "Stress columns: the largest |difference| over the bins, divided by the component's largest "
             "|Numba stress| (circumferential / radial / axial); in brackets the largest per-bin relative "
             "difference over bins with |stress| >= 10 % of that maximum.", ""]
    for case, block in result["cases"].items():
        for kind in ("same_tissue", "pipeline"):
            if kind not in block:
                continue
            lines += [f"## {case}, {kind.replace('_', ' ')}", "",
                      "| runs | agents | bonds | circ. | radial | axial | d inner (mm) | d outer (mm) |",
                      "|---|---|---|---|---|---|---|---|"]
            runs = block[kind]["runs"]
            for pair, d in block[kind]["compare"].items():
                a, b = pair.split("_vs_")
                counts = f"{runs[a]['agents']} / {runs[b]['agents']}", f"{runs[a]['bonds']} / {runs[b]['bonds']}"
                if d["stress"] is None:
                    cells = ["bins differ"] * 3
                else:
                    cells = [f"{d['stress'][c]['rel_to_max']:.2e} ({d['stress'][c]['per_bin_rel']:.2e})"
                             for c in COMPONENTS]
                lines.append(f"| {a} vs {b} | {counts[0]} | {counts[1]} | " + " | ".join(cells) +
                             f" | {d['inner_radius_diff_mm']:.2e} | {d['outer_radius_diff_mm']:.2e} |")
            walls = ", ".join(f"{k} {v['wall_s']:.0f} s" for k, v in runs.items())
            lines += ["", f"Wall times (agent part{' and FE' if kind == 'pipeline' else ''}): {walls}.", ""]
    lines += ["## Reading", "", reading(result), ""]
    return "\n".join(lines)


def _worst(result: dict, kind: str, pair_filter) -> tuple[float, float, float]:
    """(largest rel_to_max, largest per_bin_rel, largest radius difference mm) over the cases."""
    rel = per_bin = radius = 0.0
    for block in result["cases"].values():
        for pair, d in block.get(kind, {}).get("compare", {}).items():
            if not pair_filter(pair):
                continue
            radius = max(radius, d["inner_radius_diff_mm"], d["outer_radius_diff_mm"])
            if d["stress"] is not None:
                rel = max(rel, *(v["rel_to_max"] for v in d["stress"].values()))
                per_bin = max(per_bin, *(v["per_bin_rel"] for v in d["stress"].values()))
    return rel, per_bin, radius


def reading(result: dict) -> str:
    """What the tables say, from their numbers."""
    def across(p):
        return p.startswith("numba") and "lammps" in p

    def ranks(p):
        return p == "lammps1_vs_lammps2"
    st, pl = _worst(result, "same_tissue", across), _worst(result, "pipeline", across)
    st_r, pl_r = _worst(result, "same_tissue", ranks), _worst(result, "pipeline", ranks)
    seeds = _worst(result, "pipeline", lambda p: p == "numba_vs_numba_seed1")
    target = 5e-3
    text = (f"From the same bonded tissue the largest bin difference is {st[0]:.1e} of a component's "
            f"largest bin stress ({'within' if st[0] <= target else 'beyond'} the 0.5 % target), the largest "
            f"per-bin relative difference (bins above 10 % of it) {st[1]:.1e} "
            f"({'within' if st[1] <= target else 'beyond'} 0.5 %; see the tables for the case), the radii "
            f"within {st[2]:.1e} mm ({'within' if st[2] <= 1e-4 else 'beyond'} 1e-4 mm). Not attributed "
            "further; candidates: each backend's FIRE stops at its own point below coupling.equilibrium_tol "
            "(1e-4 x the characteristic force), and the rest-length classes. 1 and 2 LAMMPS ranks agree to "
            f"{max(st_r[0], pl_r[0]):.1e} (stresses) and {max(st_r[2], pl_r[2]):.1e} mm (radii).")
    if any("pipeline" in block for block in result["cases"].values()):
        text += (f" The whole runs differ more: up to {pl[0]:.1e} of a component's largest bin stress "
                 f"({pl[1]:.1e} per bin), radii {pl[2]:.1e} mm. Each backend relaxes the seeded points "
                 "(Hertz only, tolerance agents.seed_equilibrium_tol 1e-2) along its own FIRE path to a "
                 "different jammed packing; a few agents then fall outside the mesh differently and the "
                 "bond set (cutoff 1.5 (R_i + R_j)) differs, so the two runs model two samples of the "
                 f"tissue. For scale, two Numba runs seeded with agents.seed 0 and 1 differ by up to "
                 f"{seeds[0]:.1e} ({seeds[1]:.1e} per bin), radii {seeds[2]:.1e} mm. The targets can only "
                 "be asked of the backends from one tissue, not of two relaxations of the seeding.")
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="lammps_equality")
    ap.add_argument("--scenes", nargs="+", default=["coarse"])
    ap.add_argument("--ends", nargs="+", default=["fixed", "free"])
    ap.add_argument("--ranks", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--skip-pipeline", action="store_true")
    ap.add_argument("--calibration", default=CALIBRATION, help="agents.calibration of the runs")
    ap.add_argument("--merge", action="store_true", help="keep the cases of an existing OUT.json (others "
                    "than those run now) and add these")
    ap.add_argument("--md-only", action="store_true", help="rewrite OUT.md from OUT.json, run nothing")
    ap.add_argument("--out", default=str(ROOT / "results" / "lammps_equality"))
    a = ap.parse_args(argv)
    if a.md_only:
        write_text(Path(a.out + ".md"), markdown(json.loads(Path(a.out + ".json").read_text())))
        return 0
    result = {"utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "host": platform.node(),
              "calibration": CALIBRATION, "cases": {}}
    if a.merge and Path(a.out + ".json").is_file():
        result["cases"] = json.loads(Path(a.out + ".json").read_text())["cases"]
    extra = [f'agents.calibration="{a.calibration}"']
    for name in a.scenes:
        for ends in a.ends:
            block = {}
            runs = same_tissue_runs(name, ends, a.ranks, extra)
            block["same_tissue"] = {"runs": runs, "compare": compare(runs)}
            if not a.skip_pipeline:
                runs = {"numba": pipeline_run(name, ends, "numba", 1, extra),
                        "numba_seed1": pipeline_run(name, ends, "numba", 1, extra + ["agents.seed=1"])}
                for k in a.ranks:
                    runs[f"lammps{k}"] = pipeline_run(name, ends, "lammps", k, extra)
                block["pipeline"] = {"runs": runs, "compare": compare(runs)}
            label = "" if a.calibration == CALIBRATION else f", {a.calibration}"
            result["cases"][f"{name}, ends {ends}{label}"] = block
            print(json.dumps({k: v["compare"] for k, v in block.items()}, indent=1), flush=True)
    for block in result["cases"].values():
        for kind in block.values():
            for r in kind["runs"].values():
                r["bins"] = None  # not kept in the JSON
    write_json(Path(a.out + ".json"), result)
    write_text(Path(a.out + ".md"), markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
