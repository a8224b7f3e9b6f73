"""Speed-accuracy trade-off study: error against cost for every knob that costs time.

    python -m multiscale.experiments.tradeoff [--knobs mesh,radius,steps,tol,relax] [--quick]
        [--reuse KNOB:VALUE=RUN_DIR ...]

One knob at a time is swept from a base scene (the default scene, ends fixed); every run is
a separate `multiscale run` process, so its wall time and peak memory (ru_maxrss of the child)
are its own. Errors:

* `fe_inner_err_pct`: FE inner radius against the analytic thick-walled tube
  (`fe_models.tube_inflation_exact`, same material) - independent of any run;
* `circ_err_pct`, `radial_err_pct`, `axial_err_pct`: binned AB stress against the knob's
  finest run (robust measure: mean |AB - AB_ref| / mean |AB_ref| over shared bins);
* `ab_outer_err_mm`: AB outer radius against the finest run.

Writes results/tradeoff.csv, results/tradeoff.json, results/tradeoff.md (table and the
cheapest setting of each knob for a given error budget) and results/tradeoff.png (error
against wall time, one curve per knob, log-log). Knobs are merged into the existing
results: running `--knobs radius` replaces only the radius rows. `--reuse` takes a finished
run folder (summary.json + bins.csv of `multiscale run`) for one setting instead of running
it, e.g. the paper-scale run as the radius knob's reference: `--reuse radius:0.015=out/paper/fixed`
(its scene must equal the base scene with that knob's overrides; checked on agents, mesh, ends).
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from fe_models import tube_inflation_exact

from multiscale.atomic import save_figure, write_json_and_markdown, write_text
from multiscale.geometry import expected_agents
from multiscale.scene import load_scene

RESULTS = Path(__file__).resolve().parents[2] / "results"

KNOBS = {
    # knob: list of (label, overrides), coarse -> fine; the last is the knob's reference.
    "mesh": [(f"{nr}x{nt}x{nx}", [f"mesh.n_radial={nr}", f"mesh.n_circumferential={nt}",
                                   f"mesh.n_axial={nx}"])
             for nr, nt, nx in [(2, 16, 10), (4, 32, 18), (8, 64, 36), (12, 96, 54)]],
    "radius": [(f"{r}", [f"agents.radius_mm={r}"]) for r in (0.06, 0.045, 0.03, 0.0225, 0.015)],
    "steps": [(f"{n}", [f"loading.load_steps={n}"]) for n in (1, 2, 5, 10)],
    "tol": [(f"{t:g}", [f"coupling.equilibrium_tol={t}"]) for t in (1e-2, 1e-3, 3e-4, 1e-4, 3e-5)],
    "relax": [(f"{n}", [f"coupling.relax_iterations={n}"]) for n in (0, 5, 10, 25, 50, 100)],
}
QUICK = {"radius": 0.045}
BUDGETS_PCT = (20.0, 10.0, 5.0, 2.0)


def reuse_run(run_dir: Path, overrides: list[str], base: str) -> dict:
    """A finished run (summary.json, bins.csv) standing in for one sweep point; its scene
    must match the base scene with `overrides` where the results depend on it."""
    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    bins = list(csv.DictReader(io.StringIO((run_dir / "bins.csv").read_text())))
    want = load_scene(base, overrides)
    got_agents = summary["ab"]["agents"]
    checks = {
        "ends": (summary["fe"]["ends"], want["loading"]["ends"]),
        "cells": (summary["fe"]["cells"], want["mesh"]["n_radial"] * want["mesh"]["n_circumferential"]
                  * want["mesh"]["n_axial"]),
    }
    for key, (a, b) in checks.items():
        if a != b:
            raise SystemExit(f"tradeoff: error: --reuse {run_dir}: {key} is {a}, the sweep point needs {b}")
    if abs(got_agents / expected_agents(want) - 1) > 0.05:
        raise SystemExit(f"tradeoff: error: --reuse {run_dir}: {got_agents} agents, the sweep point expects "
                         f"~{expected_agents(want)} (agents.radius_mm differs?)")
    return {"summary": summary, "bins": bins, "wall_s": float(summary["wall_s"]),
            "peak_rss_mib": float(summary.get("peak_rss_mib", float("nan"))), "reused": str(run_dir)}


def run_once(overrides: list[str], base: str) -> dict:
    """One `multiscale run` in a child process: summary, bins, wall time, peak RSS."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "multiscale", "run", base, "--out", str(out), "--no-progress",
               "--set", "output.items=['summary','fe_history','bins']", *sum((["--set", o] for o in overrides), [])]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        stderr = proc.stderr.read()
        if os.waitstatus_to_exitcode(status) != 0:
            raise RuntimeError(f"run {overrides} failed: {stderr.strip().splitlines()[-1:]}")
        summary = json.loads((out / "summary.json").read_text())
        bins = list(csv.DictReader(io.StringIO((out / "bins.csv").read_text())))
    return {"summary": summary, "bins": bins, "wall_s": wall, "peak_rss_mib": usage.ru_maxrss / 1024}


def _bin_array(bins, key):
    """Bin value by (x, r) index in the grid (bins.csv rows are in grid order, 0.32 mm apart),
    so that runs on different FE meshes - whose deformed ranges differ by micrometres - meet
    in the same bins."""
    xs = sorted({float(b["x_mm"]) for b in bins})
    rs = sorted({float(b["r_mm"]) for b in bins})
    return {(xs.index(float(b["x_mm"])), rs.index(float(b["r_mm"]))): float(b[key])
            for b in bins if int(b["ab_count"]) > 0}


def binned_error(bins, ref_bins, component: str) -> float:
    a, b = _bin_array(bins, f"ab_{component}_mpa"), _bin_array(ref_bins, f"ab_{component}_mpa")
    keys = sorted(set(a) & set(b))
    if not keys:
        return float("nan")
    x = np.array([a[k] for k in keys])
    y = np.array([b[k] for k in keys])
    return float(100 * np.abs(x - y).mean() / np.abs(y).mean())


def fe_exact_error(summary: dict) -> float:
    g, fe = summary["geometry"], summary["fe"]
    inner, _, _ = tube_inflation_exact(summary["material"]["C_i0"], g["inner_radius_mm"],
                                       g["outer_radius_mm"], fe["pressure_mpa"], fe["ends"])
    return float(100 * abs(fe["inner_radius_mm"] - inner) / inner)


def sweep_knob(knob: str, base: str, quick: bool, reuse: dict) -> list[dict]:
    """Run one knob's settings (coarse -> fine) and return its rows."""
    common = [f"agents.radius_mm={QUICK['radius']}"] if quick else []
    runs = []
    rows = []
    for label, overrides in KNOBS[knob]:
        if quick and knob == "radius" and float(label) < 0.03:
            continue
        ov = (common if knob != "radius" else []) + overrides
        if (knob, label) in reuse:
            print(f"[tradeoff] {knob} = {label}: reusing {reuse[knob, label]}", flush=True)
            runs.append((label, reuse_run(reuse[knob, label], ov, base)))
            continue
        print(f"[tradeoff] {knob} = {label}", flush=True)
        runs.append((label, run_once(ov, base)))
    ref = runs[-1][1]
    for label, r in runs:
        s = r["summary"]
        rows.append({
            "knob": knob, "value": label, "wall_s": round(r["wall_s"], 2),
            "peak_rss_mib": round(r["peak_rss_mib"], 1), "agents": s["ab"]["agents"],
            "fe_dofs": s["fe"]["dofs"], "fe_inner_err_pct": fe_exact_error(s),
            "circ_err_pct": binned_error(r["bins"], ref["bins"], "circumferential"),
            "radial_err_pct": binned_error(r["bins"], ref["bins"], "radial"),
            "axial_err_pct": binned_error(r["bins"], ref["bins"], "axial"),
            "ab_outer_err_mm": abs(s["ab"]["outer_radius_mm"] - ref["summary"]["ab"]["outer_radius_mm"]),
            "circ_vs_fe_pct": s["stress"]["circumferential"]["robust_inaccuracy_pct"],
            "circ_vs_fe_average_pct": s["stress"]["circumferential"]["average_inaccuracy_pct"],
            "is_reference": r is ref, "reused_run": r.get("reused", ""),
        })
    return rows


def recommendations(rows: list[dict]) -> list[dict]:
    """Per knob and error budget: the cheapest setting whose circumferential binned AB stress
    is within the budget of the knob's finest run, with its cost relative to that run."""
    out = []
    for knob in dict.fromkeys(r["knob"] for r in rows):
        sel = [r for r in rows if r["knob"] == knob]
        ref = next(r for r in sel if r["is_reference"])
        for budget in BUDGETS_PCT:
            ok = [r for r in sel if r["circ_err_pct"] <= budget]
            best = min(ok, key=lambda r: r["wall_s"])
            out.append({"knob": knob, "budget_pct": budget, "value": best["value"],
                        "circ_err_pct": best["circ_err_pct"], "wall_s": best["wall_s"],
                        "wall_fraction_of_finest": best["wall_s"] / ref["wall_s"],
                        "peak_rss_mib": best["peak_rss_mib"], "finest": ref["value"]})
    return out


def markdown(rows: list[dict], recs: list[dict]) -> str:
    lines = ["| knob | value | agents | FE dofs | wall s | peak RSS MiB | FE inner err vs exact % | "
             "AB circ. vs finest % | AB axial vs finest % | AB outer vs finest mm | AB circ. vs FE avg / robust % |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['knob']} | {r['value']}{' (ref)' if r['is_reference'] else ''} | {r['agents']:,} | "
                     f"{r['fe_dofs']:,} | {r['wall_s']:.0f} | {r['peak_rss_mib']:.0f} | {r['fe_inner_err_pct']:.3f} | "
                     f"{r['circ_err_pct']:.1f} | {r['axial_err_pct']:.1f} | {r['ab_outer_err_mm']:.4f} | "
                     f"{r.get('circ_vs_fe_average_pct', float('nan')):.1f} / {r['circ_vs_fe_pct']:.1f} |")
    lines += ["", "Cheapest setting of each knob whose circumferential binned AB stress is within the "
              "budget of the knob's finest run:", "",
              "| knob | budget % | setting | its error % | wall s | fraction of finest's wall time |",
              "|---|---|---|---|---|---|"]
    for c in recs:
        lines.append(f"| {c['knob']} | {c['budget_pct']:g} | {c['value']} | {c['circ_err_pct']:.1f} | "
                     f"{c['wall_s']:.0f} | {c['wall_fraction_of_finest']:.2f} (finest {c['finest']}) |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    for knob in dict.fromkeys(r["knob"] for r in rows):
        sel = [r for r in rows if r["knob"] == knob and not r["is_reference"]]
        if not sel:
            continue
        t = [r["wall_s"] for r in sel]
        axes[0].loglog(t, [max(r["circ_err_pct"], 1e-3) for r in sel], "o-", label=knob)
        for r in sel:
            axes[0].annotate(r["value"], (r["wall_s"], max(r["circ_err_pct"], 1e-3)), fontsize=7)
    mesh = [r for r in rows if r["knob"] == "mesh"]
    if mesh:
        axes[1].loglog([r["wall_s"] for r in mesh], [max(r["fe_inner_err_pct"], 1e-6) for r in mesh],
                       "s-", label="mesh (FE vs analytic)")
        for r in mesh:
            axes[1].annotate(r["value"], (r["wall_s"], max(r["fe_inner_err_pct"], 1e-6)), fontsize=7)
    axes[0].set_xlabel("wall time (s)"); axes[0].set_ylabel("circumferential binned AB stress error (%)")
    axes[0].set_title("AB stress vs finest run of each knob"); axes[0].legend()
    axes[1].set_xlabel("wall time (s)"); axes[1].set_ylabel("FE inner-radius error (%)")
    axes[1].set_title("FE vs analytic tube"); axes[1].legend()
    save_figure(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--knobs", default="mesh,radius,steps,tol,relax")
    p.add_argument("--base", default="default", help="base scene (name or TOML path)")
    p.add_argument("--quick", action="store_true", help="coarser agents for the non-radius knobs")
    p.add_argument("--results", type=Path, default=RESULTS)
    p.add_argument("--reuse", action="append", default=[], metavar="KNOB:VALUE=RUN_DIR",
                   help="use a finished run folder for one sweep point (e.g. radius:0.015=out/paper/fixed)")
    args = p.parse_args(argv)
    reuse = {}
    for item in args.reuse:
        try:
            key, run_dir = item.split("=", 1)
            knob, value = key.split(":", 1)
        except ValueError:
            print(f"tradeoff: error: --reuse {item!r}: expected KNOB:VALUE=RUN_DIR", file=sys.stderr)
            return 2
        if knob not in KNOBS or value not in [lab for lab, _ in KNOBS[knob]]:
            print(f"tradeoff: error: --reuse {item!r}: no sweep point {knob} = {value}", file=sys.stderr)
            return 2
        if not (Path(run_dir) / "summary.json").exists() or not (Path(run_dir) / "bins.csv").exists():
            print(f"tradeoff: error: --reuse {item!r}: {run_dir} has no summary.json and bins.csv", file=sys.stderr)
            return 2
        reuse[knob, value] = Path(run_dir)
    knobs = [k for k in args.knobs.split(",") if k]
    unknown = set(knobs) - set(KNOBS)
    if unknown:
        print(f"tradeoff: error: unknown knob(s) {sorted(unknown)}; known: {sorted(KNOBS)}", file=sys.stderr)
        return 2
    args.results.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    previous = args.results / "tradeoff.json"
    rows = json.loads(previous.read_text())["rows"] if previous.exists() else []
    for knob in knobs:
        new = sweep_knob(knob, args.base, args.quick, reuse)
        for r in new:
            r["commit"] = commit
            r["quick"] = args.quick
        rows = [r for r in rows if r["knob"] != knob] + new
        _write(args, rows, commit)
    for r in rows:
        print(r)
    return 0


def _write(args, rows: list[dict], commit: str) -> None:
    """Write the CSV, JSON, Markdown and plot after every knob (a later failure keeps them)."""
    fields = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, restval="")
    w.writeheader(); w.writerows(rows)
    write_text(args.results / "tradeoff.csv", buf.getvalue())
    recs = recommendations(rows)
    write_json_and_markdown(args.results, "tradeoff", {"commit": commit, "base": args.base, "rows": rows,
                                                       "recommendations": recs}, markdown(rows, recs))
    plot(rows, args.results / "tradeoff.png")


if __name__ == "__main__":
    sys.exit(main())
