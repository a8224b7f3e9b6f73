"""How much the volumetric term's modulus K buys and costs, on the calibration block.

For each K (MPa) with the bond coefficients held at c1 (default 0.2 MPa, the pair-only
calibration): the block's small-strain Poisson's ratio (uniaxial tension to 1.02, lateral
faces free), its plane-strain volume ratio J = lambda lambda_y at stretch 1.1 and 1.2 (the
FE media: J = 1) and the FIRE iterations of each equilibration. Writes JSON.

    python -m multiscale.experiments.volumetric_sweep --out results/volumetric_sweep.json
"""
import argparse
import json
import math
import sys
import time

import numpy as np

from ab_models import ForceField
from multiscale.atomic import write_text
from ab_models.calibration import make_block, run_uniaxial, volume_ratio


def sweep(moduli, c1=0.2, block=(0.8, 0.5, 0.5), radius=0.015, tol=1e-3):
    """List of result rows, one per modulus (module docstring)."""
    b = make_block(block, radius, None, 1.5, 0, rest_length="initial")
    agent_volume = float(np.prod(block)) / b.tissue.n_agents
    rows = []
    for kv in moduli:
        field = ForceField([c1, 0, 0, 0, 0, 0], rest_length="initial", bond_compression="odd",
                           volume_modulus=kv, agent_volume=agent_volume)
        t0 = time.perf_counter()
        uni = run_uniaxial(b, field, [1.0, 1.02], tol=tol, mode="uniaxial")
        lat = math.sqrt(uni["lateral_stretch_y"][1] * uni["lateral_stretch_z"][1])
        ps = run_uniaxial(b, field, [1.0, 1.1, 1.2], tol=tol, mode="plane_strain")
        j = volume_ratio(ps, "plane_strain")
        rows.append({"volume_modulus_mpa": kv, "poisson_ratio_small_strain": -math.log(lat) / math.log(1.02),
                     "plane_strain_J_1p1": float(j[1]), "plane_strain_J_1p2": float(j[2]),
                     "plane_strain_stress_mpa": ps["stress_mpa"], "fire_iterations_uniaxial": uni["iterations"],
                     "fire_iterations_plane_strain": ps["iterations"], "wall_s": time.perf_counter() - t0})
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}),
              file=sys.stderr, flush=True)
    return {"c1_mpa": c1, "block_mm": list(block), "radius_mm": radius, "agents": b.tissue.n_agents,
            "agent_volume_mm3": agent_volume, "tol": tol, "rows": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moduli", default="0,0.1,0.3,1,3,10", help="K values in MPa, comma separated")
    ap.add_argument("--c1", type=float, default=0.2, help="bond c1 (MPa), other c_k 0")
    ap.add_argument("--out", default="results/volumetric_sweep.json")
    a = ap.parse_args(argv)
    moduli = [float(v) for v in a.moduli.split(",")]
    if any(not (math.isfinite(k) and k >= 0) for k in moduli) or not a.c1 > 0:
        print("error: moduli must be >= 0 MPa and c1 > 0", file=sys.stderr)
        return 2
    write_text(a.out, json.dumps(sweep(moduli, a.c1), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
