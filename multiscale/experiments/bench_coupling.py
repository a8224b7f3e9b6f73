"""Benchmark of the coupling: locate + build W for agents in the paper's tube mesh
(8 × 64 × 36 annular hexes, L 4.5 mm, radii 1.26–2.32 mm), and applying W to one load step.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m multiscale.experiments.bench_coupling [--max-agents 1770000]

Writes results/bench_coupling.json and results/bench_coupling.png. Points are uniform in the
wall volume, sorted by cell (seeded agents are grouped by cell / space-filling curve; the
random-order apply time is reported too). Timings are the best of ``--repeat`` runs after a
warm-up (Numba compile excluded and reported separately).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import coupling
import matplotlib.pyplot as plt
import numba
import numpy as np
from coupling.meshes import paper_tube_mesh

from multiscale.atomic import save_figure, write_json
from multiscale.geometry import PAPER_AGENTS


def wall_points(n, rng, ri=1.26, ro=2.32, length=4.5):
    r = np.sqrt(rng.uniform(ri ** 2, ro ** 2, n))
    t = rng.uniform(0, 2 * np.pi, n)
    return np.stack([rng.uniform(0, length, n), r * np.cos(t), r * np.sin(t)], axis=1)


def best(f, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def time_one_size(nodes, cells, M, U, rng, repeat) -> dict:
    """Times (best of ``repeat``) of locating M wall points, building W and applying it."""
    pts = wall_points(M, rng)
    # points between the faceted walls and the true circles lie outside the mesh (sag
    # 1.5 µm at Ri): snapped, as the pipeline does for agents
    c0, _ = coupling.locate(nodes, cells, pts)
    pts = pts[np.argsort(np.where(c0 < 0, cells.shape[0], c0), kind="stable")]
    t_mesh, loc = best(lambda: coupling.CellLocator(nodes, cells), repeat)
    t_locate, (cell, xi) = best(lambda: loc.locate(pts), repeat)
    t_build, interp = best(lambda: coupling.build_interpolation(nodes, cells, pts, snap_tolerance=0.015), repeat)
    out = np.empty((M, 3))
    t_apply, _ = best(lambda: interp.apply(U, out=out), max(repeat, 10))
    t_apply_rows8, _ = best(lambda: coupling.apply_operator(interp.matrix, U), max(repeat, 5))
    t_scipy, ref = best(lambda: interp.matrix @ U, repeat)
    perm = rng.permutation(M)
    interp_r = coupling.TrilinearInterpolation(interp.matrix[perm], interp.cells, interp.cell[perm],
                                               np.ascontiguousarray(interp.xi[perm]), interp.snap_distance[perm])
    t_apply_random, _ = best(lambda: interp_r.apply(U, out=out), max(repeat, 10))
    err = float(np.abs(interp.apply(U) - ref).max())
    return {"agents": M, "outside_snapped": int((c0 < 0).sum()),
            "max_snap_distance_mm": float(interp.snap_distance.max()),
            "mesh_setup_s": t_mesh, "locate_s": t_locate, "locate_and_build_W_s": t_build,
            "apply_fast_ms": 1e3 * t_apply, "apply_fast_random_order_ms": 1e3 * t_apply_random,
            "apply_rows8_ms": 1e3 * t_apply_rows8, "apply_scipy_ms": 1e3 * t_scipy,
            "fast_vs_scipy_max_abs_diff": err}


def fitted_exponents(rows: list[dict]) -> dict:
    """Exponent p of time ~ M^p over the sizes M >= 1e5 (None with fewer than two)."""
    Ms = np.array([r["agents"] for r in rows], float)
    big = Ms >= 1e5
    fit = {}
    for key in ("locate_and_build_W_s", "apply_fast_ms", "apply_scipy_ms"):
        y = np.array([r[key] for r in rows])
        fit[key] = float(np.polyfit(np.log(Ms[big]), np.log(y[big]), 1)[0]) if big.sum() >= 2 else None
    return fit


def plot(rows: list[dict], n_cells: int, path: Path) -> None:
    Ms = np.array([r["agents"] for r in rows], float)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].loglog(Ms, [r["locate_and_build_W_s"] for r in rows], "o-", label="locate + build W")
    ax[0].loglog(Ms, [r["locate_s"] for r in rows], "s--", label="locate only")
    ax[0].axhline(20, color="k", lw=0.8, ls=":", label="budget 20 s")
    ax[0].set_xlabel("agents M")
    ax[0].set_ylabel("s")
    ax[0].legend()
    ax[1].loglog(Ms, [r["apply_fast_ms"] for r in rows], "o-", label="fast (cell, ξ), sorted")
    ax[1].loglog(Ms, [r["apply_fast_random_order_ms"] for r in rows], "^-", label="fast, random order")
    ax[1].loglog(Ms, [r["apply_rows8_ms"] for r in rows], "s-", label="Numba CSR 8/row")
    ax[1].loglog(Ms, [r["apply_scipy_ms"] for r in rows], "d-", label="scipy W @ U")
    ax[1].axhline(20, color="k", lw=0.8, ls=":", label="budget 20 ms")
    ax[1].set_xlabel("agents M")
    ax[1].set_ylabel("ms per load step (M×3)")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"coupling on the paper tube mesh ({n_cells} hexes), {numba.get_num_threads()} threads")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-agents", type=int, default=PAPER_AGENTS)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)

    nodes, cells = paper_tube_mesh()
    rng = np.random.default_rng(0)
    # warm-up (Numba compile or cache load)
    t0 = time.perf_counter()
    warm = coupling.build_interpolation(nodes, cells, wall_points(1000, rng), snap_tolerance=0.015)
    warm.apply(np.zeros((nodes.shape[0], 3)))
    coupling.apply_operator(warm.matrix, np.zeros((nodes.shape[0], 3)))
    compile_s = time.perf_counter() - t0

    sizes = sorted({int(s) for s in np.geomspace(1e4, args.max_agents, 6)})
    rows = []
    U = rng.normal(scale=0.1, size=(nodes.shape[0], 3))
    for M in sizes:
        rows.append(time_one_size(nodes, cells, M, U, rng, args.repeat))
        print(json.dumps(rows[-1]))
    fit = fitted_exponents(rows)
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        commit = "unknown"
    last = rows[-1]
    result = {
        "benchmark": "bench_coupling",
        "mesh": {"cells": int(cells.shape[0]), "nodes": int(nodes.shape[0]), "n_r": 8, "n_theta": 64, "n_x": 36,
                 "length_mm": 4.5, "inner_radius_mm": 1.26, "outer_radius_mm": 2.32},
        "machine": {"nproc": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                    "platform": platform.platform(), "python": platform.python_version(),
                    "load_average": list(os.getloadavg())},
        "commit": commit,
        "numba_compile_or_cache_s": compile_s,
        "rows": rows,
        "fitted_exponent_M_ge_1e5": fit,
        "budget": {"locate_and_build_W_s": 20.0, "apply_one_step_ms": 20.0,
                   "at_agents": last["agents"],
                   "locate_and_build_W_ok": last["locate_and_build_W_s"] <= 20.0,
                   "apply_ok": last["apply_fast_ms"] <= 20.0},
    }
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "bench_coupling.json", result)
    plot(rows, int(cells.shape[0]), out_dir / "bench_coupling.png")
    print(json.dumps({"fit": fit, "budget": result["budget"]}))


if __name__ == "__main__":
    main()
