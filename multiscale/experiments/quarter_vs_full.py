"""Quarter vessel and axial slab against the full vessel: the accuracy that modelling only
the part of the vessel a scene needs costs.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m multiscale.experiments.quarter_vs_full \
        --out out/quarter_vs_full [--free] [--noise] [--results results]

Runs, back to back, each as its own `multiscale run` process (so each pays its own start-up
and JIT cache load): the default scene (full vessel, ends fixed, seed 0), the quarter scene
(seed 0), the slab scene; with --noise also both at seed 1 (realisation noise of the
seeding; and the slab at seed 1); with --free the full and quarter vessels with free ends. os.getloadavg() is
recorded before and after every run (wall times depend on what else the machine runs).

Figures (written to RESULTS/quarter_vs_full.json and .md):
* quarter vs full: `compare_bins` with the full vessel as reference, AB bins against AB
  bins and FE against FE, per component (robust inaccuracy = mean |diff| / mean |ref|, %);
  radii FE/AB inner/outer differences (mm); wall-time ratio.
* noise: full seed 0 vs full seed 1 (and quarter seed 0 vs 1), the same measures; for the
  slab: slab seed 1 vs slab seed 0, and full seed 1 vs full seed 0 on the two mid-length
  x-bins only (the slab comparison's own noise floor: two x-bins average fewer agents).
* slab vs default-fixed: the slab's two x-bins against the two bins of the long tube
  around mid-length (same r bins), radii, wall-time ratio.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from multiscale.atomic import write_json_and_markdown
from multiscale.binning import COMPONENTS, compare_bins

ITEMS = "output.items=['summary','bins','table']"


def run_case(label: str, scene: str, overrides: list[str], out: Path, reuse: bool = False) -> dict:
    """One `multiscale run` process; returns its summary plus load averages and the
    process wall time (s). reuse: take an existing out/LABEL (its record, or its summary's
    wall time with unknown load) instead of running again."""
    record = out / f"{label}.run.json"
    if reuse and (out / label / "summary.json").exists():
        if record.exists():
            return json.loads(record.read_text())
        summary = json.loads((out / label / "summary.json").read_text())
        return {"label": label, "scene": scene, "overrides": overrides, "process_wall_s": summary["wall_s"],
                "loadavg_before": [float("nan")] * 3, "loadavg_after": [float("nan")] * 3,
                "summary": summary, "bins": str(out / label / "bins.csv"), "reused": True}
    cmd = [sys.executable, "-m", "multiscale", "run", scene, "--out", str(out / label), "--overwrite",
           "--no-progress", "--set", ITEMS]
    for o in overrides:
        cmd += ["--set", o]
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()
    if res.returncode != 0:
        raise SystemExit(f"{label}: multiscale run failed ({res.returncode}):\n{res.stderr[-3000:]}")
    summary = json.loads((out / label / "summary.json").read_text())
    print(f"{label}: {wall:.1f} s, load {load0[0]:.2f} -> {load1[0]:.2f}", flush=True)
    rec = {"label": label, "scene": scene, "overrides": overrides, "process_wall_s": wall,
           "loadavg_before": list(load0), "loadavg_after": list(load1), "summary": summary,
           "bins": str(out / label / "bins.csv")}
    record.write_text(json.dumps(rec))
    return rec


def read_bins(path: str):
    """bins.csv -> (x centres (nx,), r centres (nr,), fe (nx,nr,3), ab (nx,nr,3), fe_count, ab_count)."""
    rows = list(csv.DictReader(open(path)))
    xs = sorted({float(r["x_mm"]) for r in rows})
    rs = sorted({float(r["r_mm"]) for r in rows})
    nx, nr = len(xs), len(rs)
    fe = np.full((nx, nr, 3), np.nan)
    ab = np.full((nx, nr, 3), np.nan)
    fc = np.zeros((nx, nr), int)
    ac = np.zeros((nx, nr), int)
    for r in rows:
        i, j = xs.index(float(r["x_mm"])), rs.index(float(r["r_mm"]))
        fc[i, j], ac[i, j] = int(r["fe_count"]), int(r["ab_count"])
        for c, name in enumerate(COMPONENTS):
            fe[i, j, c] = float(r[f"fe_{name}_mpa"])
            ab[i, j, c] = float(r[f"ab_{name}_mpa"])
    return np.array(xs), np.array(rs), fe, ab, fc, ac


def _radii(s):
    return {"fe_inner": s["fe"]["inner_radius_mm"], "fe_outer": s["fe"]["outer_radius_mm"],
            "ab_inner": s["ab"]["inner_radius_mm"], "ab_outer": s["ab"]["outer_radius_mm"]}


def compare(ref: dict, test: dict, x_select=None, x_select_test=None) -> dict:
    """test against ref: per component the compare_bins figures for AB vs AB and FE vs FE,
    radii differences (mm), wall-time ratio. x_select: (ref x-bin indices) to compare with
    all of test's x-bins (slab), or with test's x_select_test bins."""
    xr, rr, fer, abr, fcr, acr = read_bins(ref["bins"])
    xt, rt, fet, abt, fct, act = read_bins(test["bins"])
    if x_select is not None:
        fer, abr, fcr, acr = fer[x_select], abr[x_select], fcr[x_select], acr[x_select]
    if x_select_test is not None:
        fet, abt, fct, act = fet[x_select_test], abt[x_select_test], fct[x_select_test], act[x_select_test]
    if fer.shape != fet.shape or not np.allclose(rr, rt, atol=2e-4):
        raise SystemExit(f"bins differ: {fer.shape} vs {fet.shape}, r {rr} vs {rt}")
    out = {"ab": compare_bins(abr, abt, acr, act), "fe": compare_bins(fer, fet, fcr, fct)}
    ra, rb = _radii(ref["summary"]), _radii(test["summary"])
    out["radii_mm"] = {k: {"ref": ra[k], "test": rb[k], "diff": rb[k] - ra[k]} for k in ra}
    out["max_abs_radius_diff_mm"] = max(abs(v["diff"]) for v in out["radii_mm"].values())
    out["wall_s"] = {"ref": ref["summary"]["wall_s"], "test": test["summary"]["wall_s"],
                     "ratio": test["summary"]["wall_s"] / ref["summary"]["wall_s"],
                     "process_ref": ref["process_wall_s"], "process_test": test["process_wall_s"],
                     "process_ratio": test["process_wall_s"] / ref["process_wall_s"]}
    out["ref"], out["test"] = ref["label"], test["label"]
    return out


def _mid_bins(path: str) -> list[int]:
    xs = read_bins(path)[0]
    mid = 0.5 * (xs[0] + xs[-1])
    k = int(np.argmin(np.abs(xs - mid)))
    return sorted([k, k + 1 if xs[k] < mid else k - 1])


def markdown(res: dict) -> str:
    L = ["# Quarter vessel and axial slab against the full vessel", "",
         f"Command: `{res['command']}`; {res['date']}. Each run a separate `multiscale run` "
         "process, back to back; load average (1 min) before/after each run in the JSON.", ""]
    L += ["| run | agents | images | wall s (run) | wall s (process) | load before/after |", "|---|---|---|---|---|---|"]
    for r in res["runs"]:
        s = r["summary"]
        L.append(f"| {r['label']} | {s['ab']['agents']:,} | {s['ab'].get('images', 0):,} | {s['wall_s']:.1f} | "
                 f"{r['process_wall_s']:.1f} | {r['loadavg_before'][0]:.2f} / {r['loadavg_after'][0]:.2f} |")
    L.append("")
    for name, c in res["comparisons"].items():
        L += [f"## {name}: {c['test']} against {c['ref']}", "",
              "| component | ref AB mean (MPa) | test AB mean | AB robust % | AB average % | ref FE mean | test FE mean | FE robust % |",
              "|---|---|---|---|---|---|---|---|"]
        for comp in ("circumferential", "radial", "axial"):
            a, f = c["ab"][comp], c["fe"][comp]
            L.append(f"| {comp} | {a['fe_mean_mpa']:.5f} | {a['ab_mean_mpa']:.5f} | {a['robust_inaccuracy_pct']:.2f} | "
                     f"{a['average_inaccuracy_pct']:.2f} | {f['fe_mean_mpa']:.5f} | {f['ab_mean_mpa']:.5f} | "
                     f"{f['robust_inaccuracy_pct']:.4f} |")
        L += ["", "| radius | ref (mm) | test (mm) | diff (mm) |", "|---|---|---|---|"]
        for k, v in c["radii_mm"].items():
            L.append(f"| {k} | {v['ref']:.4f} | {v['test']:.4f} | {v['diff']:+.4f} |")
        w = c["wall_s"]
        L += ["", f"Wall time: {w['test']:.1f} s against {w['ref']:.1f} s = {100 * w['ratio']:.0f} % "
              f"(processes: {w['process_test']:.1f} / {w['process_ref']:.1f} s = {100 * w['process_ratio']:.0f} %).", ""]
    return "\n".join(L)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/quarter_vs_full"))
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--free", action="store_true", help="also full and quarter with free ends")
    p.add_argument("--noise", action="store_true", help="also full, quarter and slab at seed 1")
    p.add_argument("--reuse", action="store_true", help="reuse finished runs in --out")
    p.add_argument("--only", default="", help="comma-separated run labels to keep from the plan")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   help="extra scene overrides for every run (e.g. agents.radius_mm=0.04)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    o = args.overrides
    plan = [("full_fixed_s0", "default", o), ("quarter_fixed_s0", "quarter", o), ("slab_s0", "slab", o)]
    if args.noise:
        plan += [("full_fixed_s1", "default", o + ["agents.seed=1"]),
                 ("quarter_fixed_s1", "quarter", o + ["agents.seed=1"]),
                 ("slab_s1", "slab", o + ["agents.seed=1"])]
    if args.free:
        plan += [("full_free_s0", "default", o + ["loading.ends='free'"]),
                 ("quarter_free_s0", "quarter", o + ["loading.ends='free'"])]
    if args.only:
        keep = set(args.only.split(","))
        plan = [c for c in plan if c[0] in keep]
    runs = {label: run_case(label, scene, ov, args.out, args.reuse) for label, scene, ov in plan}
    pairs = [("quarter vs full, ends fixed", "full_fixed_s0", "quarter_fixed_s0"),
             ("slab vs full at mid-length, ends fixed", "full_fixed_s0", "slab_s0"),
             ("noise: full seed 1 vs full seed 0", "full_fixed_s0", "full_fixed_s1"),
             ("noise: quarter seed 1 vs quarter seed 0", "quarter_fixed_s0", "quarter_fixed_s1"),
             ("noise: slab seed 1 vs slab seed 0", "slab_s0", "slab_s1"),
             ("noise: full seed 1 vs full seed 0 at mid-length", "full_fixed_s0", "full_fixed_s1"),
             ("slab seed 1 vs full seed 0 at mid-length", "full_fixed_s0", "slab_s1"),
             ("quarter seed 1 vs full seed 0", "full_fixed_s0", "quarter_fixed_s1"),
             ("quarter vs full, ends free", "full_free_s0", "quarter_free_s0")]
    comps = {}
    for name, ref, test in pairs:
        if ref not in runs or test not in runs:
            continue  # a run left out of the plan (--only)
        if test.startswith("slab") and not ref.startswith("slab"):
            mid = _mid_bins(runs[ref]["bins"])
            comps[name] = compare(runs[ref], runs[test], mid)
            comps[name]["ref_x_bins"] = mid
        elif name.endswith("at mid-length"):
            mid = _mid_bins(runs[ref]["bins"])
            comps[name] = compare(runs[ref], runs[test], mid, mid)
            comps[name]["ref_x_bins"] = mid
        else:
            comps[name] = compare(runs[ref], runs[test])
    res = {"command": "python -m multiscale.experiments.quarter_vs_full " + " ".join(argv or sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d %H:%M"), "runs": list(runs.values()), "comparisons": comps}
    write_json_and_markdown(args.results, "quarter_vs_full", res, markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
