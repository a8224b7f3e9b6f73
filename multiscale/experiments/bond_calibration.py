"""Per-scene multi-test bond calibrations against the shipped one, per agent radius.

    python -m multiscale.experiments.bond_calibration [--scene default]
        [--radii 0.06,0.045,0.03,0.0225] [--calibrations auto,auto_monotone] [--stem bond_calibration]

For every radius the scene's per-scene calibrations (``agents.calibration = "auto"``: c_k >= 0,
``"auto_monotone"``: bond force positive and non-decreasing) are made, or read from the cache
(``multiscale.bond_parameters.auto_calibration``; a calibration made here records its wall
time), and the shipped calibration's c_k and K are run through the same virtual tests on the
same block (no fit). Per test: mean and largest relative stress error against the FE
material's incompressible response, the uniaxial Poisson's ratio, and the virial's own error
(volume-consistent virial mean against the boundary stress, relative). Writes
results/STEM.json and results/STEM.md.
"""
from __future__ import annotations

import argparse
import sys
import json
from pathlib import Path

import numpy as np
from ab_models.calibration import DEFAULT_TESTS, calibrate_tests

from multiscale import bond_parameters as bp
from multiscale.atomic import write_json_and_markdown
from multiscale.scene import load_scene

RESULTS = Path(__file__).resolve().parents[2] / "results"


def summary(record, name):
    """One row per test of a calibration record: errors, Poisson's ratio, virial error."""
    rows = []
    for t in record["tests"]:
        s = np.asarray(t["block_stress_mpa"])[1:]
        v = np.asarray(t["virial_volume_xx_mpa"])[1:]
        rows.append({"calibration": name, "mode": t["mode"], "stretch": t["stretch"],
                     "mean_relative_error_pct": t["mean_relative_error_pct"],
                     "max_relative_error_pct": t["max_relative_error_pct"],
                     "signed_error_pct": (100 * (s / np.asarray(t["target_stress_mpa"])[1:] - 1)).tolist(),
                     "poisson_ratio": t["poisson_ratio"],
                     "virial_error_pct": float(100 * np.mean(np.abs(v - s) / np.abs(s)))})
    return rows


def shipped_on_tests(scene, key):
    """The shipped calibration's c_k and K run through the per-scene block's tests (no fit)."""
    coefficients, volume_modulus = bp.bond_parameters(dict(scene, agents=dict(scene["agents"],
                                                                            calibration="media_paper_bonds")))
    return calibrate_tests(key["material_C_i0_mpa"], DEFAULT_TESTS, volume_moduli=(volume_modulus,),
                           size=key["block_mm"], radius=key["radius_mm"], min_distance=key["min_distance_mm"],
                           cutoff=key["bond_cutoff"], seed=key["seed"], B=key["repulsion_b_mpa"],
                           rest_length=key["rest_length"], bond_compression=key["bond_compression"],
                           initial=coefficients, max_fits=1)


def markdown(data):
    """results/STEM.md."""
    lines = ["# Per-scene multi-test bond calibration", "",
             f"Scene `{data['scene']}`; block {bp.AUTO_BLOCK_RADII} agent radii, seeded and relaxed as the vessel. "
             "Signed error of the block's stress against the FE material's incompressible response at each "
             "stretch (%), uniaxial Poisson's ratio, virial error = mean |volume-consistent virial - boundary "
             "stress| / |boundary stress|. Command: `" + data["command"] + "`.", "",
             "| radius mm | calibration | c_1..c_6 MPa | K MPa | agents | wall s |", "|---|---|---|---|---|---|"]
    for c in data["calibrations"]:
        coeffs = ", ".join(f"{x:.4g}" for x in c["coefficients_mpa"])
        wall = f"{c['wall_s']:.0f}" if c.get("wall_s") is not None else "cached"
        lines.append(f"| {c['radius_mm']} | {c['calibration']} | {coeffs} | {c['volume_modulus_mpa']:g} | "
                     f"{c['agents']:,} | {wall} |")
    lines += ["", "| radius mm | calibration | test | stretches | signed error % | mean abs % | Poisson | virial err % |",
              "|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        nu = "" if not np.isfinite(r["poisson_ratio"]) else f"{r['poisson_ratio']:.3f}"
        lines.append(f"| {r['radius_mm']} | {r['calibration']} | {r['mode']} | {r['stretch'][1]}-{r['stretch'][-1]} | "
                     + ", ".join(f"{e:+.1f}" for e in r["signed_error_pct"])
                     + f" | {r['mean_relative_error_pct']:.1f} | {nu} | {r['virial_error_pct']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m multiscale.experiments.bond_calibration",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="default")
    ap.add_argument("--radii", default="0.06,0.045,0.03,0.0225")
    ap.add_argument("--calibrations", default="auto,auto_monotone")
    ap.add_argument("--stem", default="bond_calibration")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    data = {"scene": args.scene, "calibrations": [], "rows": [],
            "command": "python -m multiscale.experiments.bond_calibration " + " ".join(sys.argv[1:] if argv is None else argv)}
    for r in [float(x) for x in args.radii.split(",")]:
        for name in args.calibrations.split(","):
            scene = load_scene(args.scene, [f"agents.radius_mm={r}", f"agents.calibration={name}"])
            record = json.loads(bp.auto_calibration(scene, log=print).read_text())
            prov = record.get("provenance", {})
            data["calibrations"].append({"radius_mm": r, "calibration": name, "agents": record["block"]["agents"],
                                         "coefficients_mpa": record["coefficients_mpa"],
                                         "volume_modulus_mpa": record["volume_modulus_mpa"],
                                         "wall_s": prov.get("wall_s"), "key": prov.get("key")})
            data["rows"] += [dict(row, radius_mm=r) for row in summary(record, name)]
        shipped = shipped_on_tests(scene, bp.auto_calibration_key(scene))
        data["rows"] += [dict(row, radius_mm=r) for row in summary(shipped, "media_paper_bonds")]
        write_json_and_markdown(args.results, args.stem, data, markdown(data))
        print(markdown(data), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
