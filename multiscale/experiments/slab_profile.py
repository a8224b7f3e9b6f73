"""Per-agent stresses of an axial slab against the full vessel, by distance from the slab's
end planes (where the agents are mirrored): where does the slab's excess come from?

    python -m multiscale.experiments.slab_profile SLAB_RUN FULL_RUN [--results results]

SLAB_RUN and FULL_RUN are `multiscale run` folders written with the output item
``agents_vtp`` (e.g. ``multiscale run slab --out out/slab --set
'output.items=["summary","bins","agents_vtp"]'`` and the same for ``default``). Slab agents
are grouped by the distance of their reference position from the nearer end plane; the full
vessel's agents of the same axial window around mid-length by the distance from the window's
edges (a control: no planes there). Writes RESULTS/slab_profile.json and .md (means in kPa).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyvista as pv

from multiscale.atomic import write_json_and_markdown

COMPONENTS = ("circumferential", "radial", "axial")
EDGES_MM = (0.0, 0.005, 0.03, 0.06, 0.10, 0.15, 0.20, 10.0)


def read_agents(run: Path):
    """(reference positions (M,3) mm, {component: (M,) MPa}) from RUN/agents.vtp."""
    path = run / "agents.vtp"
    if not path.is_file():
        raise SystemExit(f"{path}: not found (run with output item agents_vtp)")
    m = pv.read(str(path))
    ref = np.asarray(m.points) - np.asarray(m["displacement_mm"])
    return ref, {k: np.asarray(m[f"{k}_stress_mpa"]) for k in COMPONENTS}


def profile(slab: Path, full: Path) -> dict:
    xs, ss = read_agents(slab)
    xf, sf = read_agents(full)
    x0, x1 = float(xs[:, 0].min()), float(xs[:, 0].max())
    half = 0.5 * (x1 - x0)
    mid = 0.5 * (xf[:, 0].min() + xf[:, 0].max())
    win = np.abs(xf[:, 0] - mid) <= half
    d_slab = np.minimum(xs[:, 0] - x0, x1 - xs[:, 0])
    d_full = half - np.abs(xf[win, 0] - mid)
    rows = []
    for a, b in zip(EDGES_MM[:-1], EDGES_MM[1:]):
        ms, mf = (d_slab >= a) & (d_slab < b), (d_full >= a) & (d_full < b)
        row = {"from_mm": a, "to_mm": min(b, half), "slab_agents": int(ms.sum()), "full_agents": int(mf.sum())}
        for k in COMPONENTS:
            s = float(ss[k][ms].mean()) if ms.any() else float("nan")
            f = float(sf[k][win][mf].mean()) if mf.any() else float("nan")
            row[k] = {"slab_kpa": 1e3 * s, "full_kpa": 1e3 * f, "ratio": s / f if f else float("nan")}
        rows.append(row)
    return {"slab_run": str(slab), "full_run": str(full), "slab_length_mm": x1 - x0,
            "slab_agents": int(len(xs)), "full_window_agents": int(win.sum()), "rows": rows}


def markdown(res: dict) -> str:
    L = ["# Slab stresses by distance from its mirrored end planes", "",
         f"Slab {res['slab_run']} ({res['slab_agents']:,} agents, {res['slab_length_mm']:.2f} mm) against the "
         f"agents of the same axial window at mid-length of {res['full_run']} ({res['full_window_agents']:,}); "
         "distance from the nearer end plane (slab) or window edge (full). Mean per-agent virial stress, kPa.", "",
         "| distance (mm) | slab agents | full agents | " + " | ".join(f"{k} slab / full (ratio)" for k in COMPONENTS)
         + " |", "|---|---|---|" + "---|" * len(COMPONENTS)]
    for r in res["rows"]:
        cells = [f"{r[k]['slab_kpa']:.3f} / {r[k]['full_kpa']:.3f} ({r[k]['ratio']:.3f})" for k in COMPONENTS]
        L.append(f"| {r['from_mm']:.3f}–{r['to_mm']:.3f} | {r['slab_agents']:,} | {r['full_agents']:,} | "
                 + " | ".join(cells) + " |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("slab", type=Path)
    p.add_argument("full", type=Path)
    p.add_argument("--results", type=Path, default=Path("results"))
    args = p.parse_args(argv)
    res = profile(args.slab, args.full)
    write_json_and_markdown(args.results, "slab_profile", res, markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
