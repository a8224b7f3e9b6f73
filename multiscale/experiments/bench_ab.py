"""Benchmarks of ab_models on the paper's vessel (L 4.5 mm, radii 1.26-2.32 mm, r 0.015 mm).

Writes results/bench_ab.json. Run: OPENBLAS_NUM_THREADS=1 .venv/bin/python -m multiscale.experiments.bench_ab
(first run includes Numba compilation; timings are taken after a warm-up).

What is counted for "pair interactions/s": one force evaluation visits every entry of the
merged neighbour list (bonds + all pairs within r_i + r_j + skin), each undirected pair
from both sides (each agent sums its own neighbours; no atomics). We report entries/s
(directed pair evaluations), undirected pairs/s (half of that) and force-producing
undirected pairs/s (bonded or overlapping), per force + integrator step.
"""
import json
import os
import resource
import subprocess
import sys
import time

import numba
import numpy as np

import ab_models as ab
from ab_models import integrate_kernels as ik
from ab_models._atomic import write_text_atomic
from ab_models.dynamics import neighbour_list

L, RI, RO, R = 4.5, 1.26, 2.32, 0.015
PAPER_AGENTS = 1767269


def tube_inside(q):
    r2 = q[:, 1] ** 2 + q[:, 2] ** 2
    return (r2 >= RI * RI) & (r2 <= RO * RO) & (q[:, 0] >= 0) & (q[:, 0] <= L)


def machine():
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    return {"nproc": os.cpu_count(), "numba_threads": numba.get_num_threads(), "commit": head,
            "loadavg_at_start": os.getloadavg(), "python": sys.version.split()[0], "numba": numba.__version__,
            "note": "other engineers share the 2 cores during development: timings are pessimistic"}


def bench_scipy_vs_bridson(box=0.3, d=None):
    from scipy.stats import qmc
    d = d or ab.default_min_distance(R)
    out = {"box_mm": box, "min_distance_mm": d}
    t = time.perf_counter()
    p = ab.seed_poisson_disc(None, [0, 0, 0], [box] * 3, d, seed=1)
    dt = time.perf_counter() - t
    out["bridson"] = {"points": len(p), "s": dt, "points_per_s": len(p) / dt, "n_d3_over_V": len(p) * d ** 3 / box ** 3}
    eng = qmc.PoissonDisk(d=3, radius=d / box, seed=1)
    t = time.perf_counter()
    q = eng.fill_space() * box
    dt = time.perf_counter() - t
    out["scipy_qmc_PoissonDisk"] = {"points": len(q), "s": dt, "points_per_s": len(q) / dt,
                                    "n_d3_over_V": len(q) * d ** 3 / box ** 3}
    return out


def main():
    res = {"machine": machine()}
    # warm-up (compilation) on a small problem
    p = ab.seed_poisson_disc(None, [0, 0, 0], [0.3, 0.3, 0.3], 0.026)
    t = ab.make_tissue(p, R)
    f = ab.ForceField([0.05, 0, 0, 0, 0, 180.0])
    ab.equilibrate(t, f, max_iterations=5)
    ab.follow_trajectory(t, f, np.zeros_like(t.positions), substeps=1, relax_iterations=2)
    res["seeding_vs_scipy"] = bench_scipy_vs_bridson()

    d = ab.default_min_distance(R)
    t0 = time.perf_counter()
    pts = ab.seed_poisson_disc(tube_inside, [0, -RO, -RO], [L, RO, RO], d, seed=0)
    t_seed = time.perf_counter() - t0
    t1 = time.perf_counter()
    tissue = ab.make_tissue(pts, R, cutoff=1.2)
    t_bond = time.perf_counter() - t1
    res["vessel_seeding"] = {"min_distance_mm": d, "agents": len(pts), "paper_agents": PAPER_AGENTS,
                             "count_error_pct": 100 * (len(pts) / PAPER_AGENTS - 1), "seed_s": t_seed,
                             "agents_per_s": len(pts) / t_seed, "make_tissue_s (morton sort + cKDTree bonds + CSR)": t_bond,
                             "seeded_and_bonded_s": t_seed + t_bond, "bonds": tissue.n_bonds}
    del pts
    field = ab.ForceField([0.05, 0, 0, 0, 0, 180.0])
    t2 = time.perf_counter()
    nl = neighbour_list(tissue)
    t_nl = time.perf_counter() - t2
    fbuf = np.empty_like(tissue.positions)
    mobile = tissue.mobile
    zero = np.zeros((1, 3))
    steps = 20
    ab.tissue_forces(tissue, field, out=fbuf)
    times = []
    for _ in range(steps):
        ts = time.perf_counter()
        ab.tissue_forces(tissue, field, out=fbuf)
        st = ik.force_stats(fbuf, np.broadcast_to(zero, fbuf.shape), mobile)
        ik.axpy_masked(tissue.positions, fbuf, mobile, 1e-12 / max(np.sqrt(st[3]), 1e-30))
        times.append(time.perf_counter() - ts)
    tstep = float(np.median(times))
    # force-producing pairs (bonded or overlapping) at this state
    src = np.repeat(np.arange(tissue.n_agents), np.diff(nl.ptr))
    dd = np.linalg.norm(tissue.positions[nl.nbr] - tissue.positions[src], axis=1)
    active = int(np.count_nonzero((nl.rest > 0) | (dd < tissue.radius[src] + tissue.radius[nl.nbr])) // 2)
    del src, dd
    res["force_step"] = {"agents": tissue.n_agents, "neighbour_entries": nl.n_entries,
                         "neighbour_list_build_s": t_nl, "median_force_plus_step_s": tstep,
                         "directed_pair_evaluations_per_s": nl.n_entries / tstep,
                         "undirected_pairs_per_s": 0.5 * nl.n_entries / tstep,
                         "force_producing_undirected_pairs": active,
                         "force_producing_pairs_per_s": active / tstep, "steps": steps}
    nbytes = sum(getattr(tissue, k).nbytes for k in ("positions", "reference", "radius", "layer", "mobile",
                                                     "bond_ptr", "bond_nbr", "bond_rest", "order"))
    nbytes_nl = nl.ptr.nbytes + nl.nbr.nbytes + nl.rest.nbytes + nl.coef_row.nbytes + nl.x0.nbytes
    res["memory"] = {"tissue_arrays_gib": nbytes / 2 ** 30, "neighbour_list_gib": nbytes_nl / 2 ** 30,
                     "process_peak_rss_gib (incl. seeding and cKDTree transients)":
                         resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20}
    out = "results/bench_ab.json"
    write_text_atomic(out, json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
