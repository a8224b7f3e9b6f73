"""Speed-accuracy trade-off study (issue 5): error against cost for every knob that costs time.

    python -m multiscale.experiments.tradeoff [--knobs mesh,radius,steps,tol] [--quick]

One knob at a time is swept from a base scene (the default scene, ends fixed); every run is
a separate `multiscale run` process, so its wall time and peak memory (ru_maxrss of the child)
are its own. Errors:

* `fe_inner_err_pct`: FE inner radius against the analytic thick-walled tube
  (`fe_models.tube_inflation_exact`, same material) - independent of any run;
* `circ_err_pct`, `radial_err_pct`, `axial_err_pct`: binned AB stress against the knob's
  finest run (robust measure: mean |AB - AB_ref| / mean |AB_ref| over shared bins);
* `ab_outer_err_mm`: AB outer radius against the finest run.

Writes results/tradeoff.csv, results/tradeoff.json and results/tradeoff.png (error against
wall time, one curve per knob, log-log).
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

import numpy as np

RESULTS = Path(__file__).resolve().parents[2] / "results"

KNOBS = {
    # knob: list of (label, overrides), coarse -> fine; the last is the knob's reference.
    "mesh": [(f"{nr}x{nt}x{nx}", [f"mesh.n_radial={nr}", f"mesh.n_circumferential={nt}",
                                   f"mesh.n_axial={nx}"])
             for nr, nt, nx in [(2, 16, 10), (4, 32, 18), (8, 64, 36), (12, 96, 54)]],
    "radius": [(f"{r}", [f"agents.radius_mm={r}"]) for r in (0.06, 0.045, 0.03, 0.0225, 0.015)],
    "steps": [(f"{n}", [f"loading.load_steps={n}"]) for n in (1, 2, 5, 10)],
    "tol": [(f"{t:g}", [f"coupling.equilibrium_tol={t}"]) for t in (1e-1, 3e-2, 1e-2, 3e-3, 1e-3)],
}
QUICK = {"radius": 0.045}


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
    return {(b["x_mm"], b["r_mm"]): float(b[key]) for b in bins if int(b["ab_count"]) > 0}


def binned_error(bins, ref_bins, component: str) -> float:
    a, b = _bin_array(bins, f"ab_{component}_mpa"), _bin_array(ref_bins, f"ab_{component}_mpa")
    keys = sorted(set(a) & set(b))
    if not keys:
        return float("nan")
    x = np.array([a[k] for k in keys])
    y = np.array([b[k] for k in keys])
    return float(100 * np.abs(x - y).mean() / np.abs(y).mean())


def fe_exact_error(summary: dict) -> float:
    from fe_models import tube_inflation_exact
    g, fe = summary["geometry"], summary["fe"]
    inner, _, _ = tube_inflation_exact(summary["material"]["C_i0"], g["inner_radius_mm"],
                                       g["outer_radius_mm"], fe["pressure_mpa"], fe["ends"])
    return float(100 * abs(fe["inner_radius_mm"] - inner) / inner)


def sweep(knobs: list[str], base: str, quick: bool) -> list[dict]:
    rows = []
    common = [f"agents.radius_mm={QUICK['radius']}"] if quick else []
    for knob in knobs:
        runs = []
        for label, overrides in KNOBS[knob]:
            if quick and knob == "radius" and float(label) < 0.03:
                continue
            print(f"[tradeoff] {knob} = {label}", flush=True)
            ov = (common if knob != "radius" else []) + overrides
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
                "is_reference": r is ref,
            })
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--knobs", default="mesh,radius,steps,tol")
    p.add_argument("--base", default="default", help="base scene (name or TOML path)")
    p.add_argument("--quick", action="store_true", help="coarser agents for the non-radius knobs")
    p.add_argument("--results", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    knobs = [k for k in args.knobs.split(",") if k]
    unknown = set(knobs) - set(KNOBS)
    if unknown:
        print(f"tradeoff: error: unknown knob(s) {sorted(unknown)}; known: {sorted(KNOBS)}", file=sys.stderr)
        return 2
    rows = sweep(knobs, args.base, args.quick)
    from multiscale.atomic import write_json, write_text
    args.results.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader(); w.writerows(rows)
    write_text(args.results / "tradeoff.csv", buf.getvalue())
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    write_json(args.results / "tradeoff.json", {"commit": commit, "base": args.base,
                                                 "quick": args.quick, "rows": rows})
    plot(rows, args.results / "tradeoff.png")
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
