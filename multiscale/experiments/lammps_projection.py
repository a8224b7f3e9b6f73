"""What the agent stage would cost on a cluster: a strong- and weak-scaling projection of the
LAMMPS backend from this machine's measured per-rank cost.

    python -m multiscale.experiments.lammps_projection [--bench results/bench_lammps.json]
        [--summary results/paper/fixed_summary.json]

Inputs, all measured: the LAMMPS backend's agent-steps/s on the paper vessel on 1 and 2 ranks
and the Numba backend's on the same tissue and steps (``python -m ab_lammps.bench --vessel 4.5``);
the agent iterations of the paper-scale run (its pre-equilibration, drive and final
equilibration, from its summary); LAMMPS's ghost cut-off rule (``ab_lammps.prepare``).

Model. One agent-step costs c = 1 / (1-rank agent-steps/s) core-seconds. With n agents per
rank in a cubic sub-domain of n^(1/3) agent spacings a side, each rank also keeps the agents
within the ghost cut-off h (in spacings) of its faces: g(n) = (1 + 2 h / n^(1/3))^3 - 1 ghosts
per owned agent. Parallel efficiency E(n) = 1 / (1 + beta g(n)): beta, the cost of a ghost
relative to an owned agent-step, is fixed by LAMMPS's own statement that its standard
benchmarks run at above 50 % parallel efficiency from a few hundred atoms per core, closer to
100 % for many more (LAMMPS manual, "Benchmarks", doc/src/Speed_bench.rst: the LJ benchmark,
2.5 sigma cut-off plus 0.3 sigma skin at density 0.8442; E = 0.5 at 300 atoms per core fixes
beta, printed in the .md). Time of a run: N x iterations x c / (P x E(N/P)) on P
cores. Weak scaling keeps N/P fixed; strong scaling keeps N. The 2-rank measurement here is
printed beside the model's E for its n (on a 2-core machine the two ranks also share the
memory bandwidth). Writes results/lammps_projection.json and .md.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from multiscale.atomic import write_json_and_markdown

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"
#: LJ benchmark geometry behind LAMMPS's rule of thumb: cut-off + skin (sigma) and spacing
LJ_GHOST_SPACINGS = (2.5 + 0.3) / 0.8442 ** (-1.0 / 3.0)
LJ_HALF_EFFICIENCY_ATOMS = 300.0
#: agent spacing in agent radii at the project's Poisson-disc density (8.9 R^3 per agent)
SPACING_RADII = 8.9 ** (1.0 / 3.0)
#: ghost cut-off of ab_lammps in agent radii: 1.25 x the longest bond (1.5 (R_i + R_j) = 3 R)
#: + skin R; with the volumetric term 2.5 bond lengths + skin
GHOST_RADII = {"pair and bond": 1.25 * 3.0 + 1.0, "with the volumetric term": 2.5 * 3.0 + 1.0}
AGENTS = (1_770_877, 10_000_000, 100_000_000)
CORES = (2, 16, 64, 256, 1024, 4096)
WEAK_PER_CORE = (10_000, 100_000, 1_000_000)


def ghosts_per_agent(n: float, h: float) -> float:
    """Ghost agents per owned agent of a cubic sub-domain of n agents, ghost depth h spacings."""
    return (1.0 + 2.0 * h / n ** (1.0 / 3.0)) ** 3 - 1.0


BETA = 1.0 / ghosts_per_agent(LJ_HALF_EFFICIENCY_ATOMS, LJ_GHOST_SPACINGS)


def efficiency(n: float, h: float) -> float:
    """Parallel efficiency at n agents per rank, ghost depth h spacings (module docstring)."""
    return 1.0 / (1.0 + BETA * ghosts_per_agent(n, h))


def iterations_of(summary: dict) -> int:
    """Force evaluations of a run's agent stage: pre-equilibration, drive steps, final FIRE."""
    ab = summary["ab"]
    return int(ab["pre_equilibration"]["iterations"] + sum(s["iterations"] for s in ab["drive"]["steps"])
               + ab["drive"]["equilibration"]["iterations"])


def project(bench: dict, summary: dict) -> dict:
    runs = {(r["backend"], r["ranks"], r["threads"]): r for r in bench["throughput"]["runs"]}
    one, two = runs[("lammps", 1, 1)], runs[("lammps", 2, 1)]
    cost = 1.0 / one["agent_steps_per_s"]  # core-seconds per agent-step
    n_paper = bench["throughput"]["agents"]
    iters = iterations_of(summary)
    h = {k: v / SPACING_RADII for k, v in GHOST_RADII.items()}
    out = {"bench_command": bench["throughput"]["command"], "bench_load_average": bench["throughput"]["load_average"],
           "lammps_1_rank_agent_steps_per_s": one["agent_steps_per_s"],
           "lammps_2_ranks_agent_steps_per_s": two["agent_steps_per_s"],
           "numba_agent_steps_per_s": {str(k[2]): r["agent_steps_per_s"] for k, r in runs.items() if k[0] == "numba"},
           "measured_2_rank_efficiency": two["agent_steps_per_s"] / (2 * one["agent_steps_per_s"]),
           "model_2_rank_efficiency": efficiency(n_paper / 2, h["pair and bond"]),
           "core_s_per_agent_step": cost, "iterations_per_run": iters, "beta": BETA, "ghost_spacings": h,
           "peak_rss_mb_per_agent_1_rank": one.get("peak_rss_mb_rank0", float("nan")) / n_paper,
           "strong": [], "weak": []}
    for label, depth in h.items():
        for n in AGENTS:
            for p in CORES:
                e = efficiency(n / p, depth)
                out["strong"].append({"terms": label, "agents": n, "cores": p, "agents_per_core": n / p,
                                      "efficiency": e, "run_min": n * iters * cost / (p * e) / 60.0})
        for per in WEAK_PER_CORE:
            e = efficiency(per, depth)
            out["weak"].append({"terms": label, "agents_per_core": per, "efficiency": e,
                                "run_min": per * iters * cost / e / 60.0})
    return out


def _time(minutes: float) -> str:
    return f"{minutes:.1f} min" if minutes >= 1 else f"{60 * minutes:.0f} s"


def markdown(d: dict) -> str:
    lines = ["# The LAMMPS agent stage on a cluster: a projection from this machine", "",
             f"From `{d['bench_command']}` (load average at its start {d['bench_load_average'][0]:.2f}) and "
             f"the paper-scale run's {d['iterations_per_run']} force evaluations (pre-equilibration, drive, "
             "final equilibration). Written by `python -m multiscale.experiments.lammps_projection`; the model "
             "is in that script's docstring.", "",
             f"* Measured: LAMMPS {d['lammps_1_rank_agent_steps_per_s'] / 1e6:.2f} M agent-steps/s on 1 rank, "
             f"{d['lammps_2_ranks_agent_steps_per_s'] / 1e6:.2f} M on 2 (efficiency "
             f"{d['measured_2_rank_efficiency']:.2f}; the model says {d['model_2_rank_efficiency']:.2f} for "
             "the ghosts alone; the two ranks also share this machine's memory bandwidth); Numba "
             + ", ".join(f"{v / 1e6:.2f} M with {k} thread(s)" for k, v in d["numba_agent_steps_per_s"].items())
             + ".",
             f"* Cost {d['core_s_per_agent_step'] * 1e9:.0f} core-ns per agent-step; ghost-cost factor beta = "
             f"{d['beta']:.3f} (LAMMPS's 50 %-at-300-atoms rule for its LJ benchmark); ghost depth "
             + ", ".join(f"{v:.2f} spacings {k}" for k, v in d["ghost_spacings"].items()) + ".",
             f"* Memory of a LAMMPS rank: {d['peak_rss_mb_per_agent_1_rank'] * 1e3:.2f} kB per agent (1 rank, "
             "paper vessel).", "",
             "## Strong scaling: time of one run's agent stage (parallel efficiency)", "",
             "| terms | agents | " + " | ".join(f"{p} cores" for p in CORES) + " |",
             "|---|---|" + "---|" * len(CORES)]
    for label in d["ghost_spacings"]:
        for n in AGENTS:
            rows = [r for r in d["strong"] if r["terms"] == label and r["agents"] == n]
            lines.append(f"| {label} | {n:,} | " + " | ".join(
                f"{_time(r['run_min'])} (E {r['efficiency']:.2f})" for r in rows) + " |")
    lines += ["", "## Weak scaling: agents per core fixed, any number of cores", "",
              "| terms | agents per core | efficiency | time per run |", "|---|---|---|---|"]
    for r in d["weak"]:
        lines.append(f"| {r['terms']} | {r['agents_per_core']:,} | {r['efficiency']:.2f} | {_time(r['run_min'])} |")
    lines += ["", "The projection covers the agent stage's pair and bond work only. Not in it: the volumetric "
              "term, which the LAMMPS backend computes in a NumPy callback on every rank (its cost at scale is "
              "not measured), and seeding, bonding, locating the agents in the FE mesh and the analysis, which "
              "run in one process (the project's rank 0) and do not shrink with more cores.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m multiscale.experiments.lammps_projection",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--bench", default=str(RESULTS / "bench_lammps.json"))
    ap.add_argument("--summary", default=str(RESULTS / "paper" / "fixed_summary.json"))
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    data = project(json.loads(Path(args.bench).read_text()), json.loads(Path(args.summary).read_text()))
    data["command"] = "python -m multiscale.experiments.lammps_projection " + " ".join(
        sys.argv[1:] if argv is None else argv)
    write_json_and_markdown(args.results, "lammps_projection", data, markdown(data))
    print(markdown(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
