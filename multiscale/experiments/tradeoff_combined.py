"""Combined knobs against the paper-scale run: the cheapest settings for a 5 % budget.

    python -m multiscale.experiments.tradeoff_combined PAPER_FIXED_RUN_DIR

PAPER_FIXED_RUN_DIR: a finished `multiscale run paper_fixed` (summary.json, bins.csv). Runs
the default scene with coarse agents on the coarse and default meshes (each its own process,
as in `tradeoff`) and writes results/tradeoff_combined.json: circumferential and axial binned
AB stress error and AB outer-radius error against the paper-scale run, wall time, peak RSS.
"""
import csv
import io
import json
import sys
from pathlib import Path

from multiscale.atomic import write_json
from multiscale.experiments import tradeoff as tr

def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or not (Path(argv[0]) / "bins.csv").exists() or not (Path(argv[0]) / "summary.json").exists():
        print("tradeoff_combined: error: give the folder of a finished paper_fixed run (summary.json, bins.csv)",
              file=sys.stderr)
        return 2
    ref_dir = Path(argv[0])
    ref_bins = list(csv.DictReader(io.StringIO((ref_dir / "bins.csv").read_text())))
    ref = json.loads((ref_dir / "summary.json").read_text())
    rows = []
    for radius, mesh in [(0.06, (4, 32, 18)), (0.045, (4, 32, 18)), (0.06, (8, 64, 36))]:
        ov = [f"agents.radius_mm={radius}", f"mesh.n_radial={mesh[0]}", f"mesh.n_circumferential={mesh[1]}",
              f"mesh.n_axial={mesh[2]}"]
        r = tr.run_once(ov, "default")
        s = r["summary"]
        rows.append({"radius_mm": radius, "mesh": "x".join(map(str, mesh)), "agents": s["ab"]["agents"],
                     "wall_s": round(r["wall_s"], 1), "peak_rss_mib": round(r["peak_rss_mib"]),
                     "circ_err_vs_paper_scale_pct": round(tr.binned_error(r["bins"], ref_bins, "circumferential"), 2),
                     "axial_err_vs_paper_scale_pct": round(tr.binned_error(r["bins"], ref_bins, "axial"), 2),
                     "ab_outer_err_mm": round(abs(s["ab"]["outer_radius_mm"] - ref["ab"]["outer_radius_mm"]), 4),
                     "fraction_of_paper_scale_wall": round(r["wall_s"] / ref["wall_s"], 3)})
        print(rows[-1], flush=True)
    out = {"reference": {"run": str(ref_dir), "wall_s": ref["wall_s"], "agents": ref["ab"]["agents"]},
           "rows": rows}
    write_json(tr.RESULTS / "tradeoff_combined.json", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
