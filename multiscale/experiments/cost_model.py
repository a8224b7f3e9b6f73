"""Rates for `multiscale run --dry-run`, from measured runs.

    python -m multiscale.experiments.cost_model out/paper-default/summaries.json [...]

Reads the summaries of finished runs (the pressurisation experiment's summaries.json or
single summary.json files) and writes results/cost_model.json: FE seconds per Newton
iteration and dof, AB seconds per agent, bonds per agent and peak memory per agent, each the
mean over the runs given (peak memory as base + per-agent slope when the runs differ in
size), with the runs' sizes and the commit they were measured at.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from multiscale.atomic import write_json

RESULTS = Path(__file__).resolve().parents[2] / "results"


def _summaries(paths):
    for p in paths:
        data = json.loads(Path(p).read_text())
        yield from (data["cases"].values() if "cases" in data else [data])


def rates(summaries: list[dict]) -> dict:
    fe = [s["fe"]["wall_s"] / (s["fe"]["newton_iterations"] * s["fe"]["dofs"]) for s in summaries]
    its = [s["fe"]["newton_iterations"] / s["fe"]["load_steps"] for s in summaries]
    ab = [s["ab"]["wall_s"] / s["ab"]["agents"] for s in summaries]
    bonds = [s["ab"]["bonds"] / s["ab"]["agents"] for s in summaries]
    mem = [s["peak_rss_mib"] * 2**20 / s["ab"]["agents"] for s in summaries if "peak_rss_mib" in s]
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    out = {"fe_seconds_per_newton_per_dof": mean(fe), "newton_iterations_per_step": mean(its),
           "ab_seconds_per_agent": mean(ab), "bonds_per_agent": mean(bonds),
           "runs": [{"scene": s["scene"], "ends": s["fe"]["ends"], "agents": s["ab"]["agents"],
                     "dofs": s["fe"]["dofs"], "wall_s": s["wall_s"]} for s in summaries]}
    if mem:
        out["bytes_per_agent"] = mean(mem)
        agents = [s["ab"]["agents"] for s in summaries if "peak_rss_mib" in s]
        if len(set(agents)) > 1:
            # peak memory = base (interpreter, dolfinx, FE) + per agent: least squares
            rss = [s["peak_rss_mib"] * 2**20 for s in summaries if "peak_rss_mib" in s]
            slope, base = np.polyfit(agents, rss, 1)
            out["bytes_per_agent"], out["base_bytes"] = float(slope), float(base)
    return out


def main(argv=None) -> int:
    paths = sys.argv[1:] if argv is None else argv
    if not paths:
        print("cost_model: error: give one or more summaries.json / summary.json files", file=sys.stderr)
        return 2
    out = rates(list(_summaries(paths)))
    out["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    write_json(RESULTS / "cost_model.json", out)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
