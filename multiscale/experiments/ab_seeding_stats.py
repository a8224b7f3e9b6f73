"""Seeding statistics for the paper's vessel (L 4.5 mm, radii 1.26-2.32 mm, r 0.015 mm):
global Poisson-disc seeding (count vs min distance, min pair distance, neighbour counts,
density CV over 0.32 mm (x, r) bins) and the paper's per-FE-cell seeding on the 8 x 64 x 36
hex tube (interface overlaps/gaps before and after equilibrating a chunk of the wall).

Writes results/ab_seeding_stats.json. Run:
OPENBLAS_NUM_THREADS=1 .venv/bin/python -m multiscale.experiments.ab_seeding_stats
"""
import json
import os
import subprocess
import time

import numba
import numpy as np
from scipy.spatial import cKDTree

import ab_models as ab
from coupling import locate
from coupling.meshes import paper_tube_mesh
from multiscale.atomic import write_text

L, RI, RO, R = 4.5, 1.26, 2.32, 0.015
PAPER_AGENTS = 1767269
NR, NT, NX = 8, 64, 36
BIN = 0.32


def tube_inside(q):
    r2 = q[:, 1] ** 2 + q[:, 2] ** 2
    return (r2 >= RI * RI) & (r2 <= RO * RO) & (q[:, 0] >= 0) & (q[:, 0] <= L)


def tube_mesh():
    """Structured hex tube: nodes (N,3), cells (E,8) in dolfinx tensor-product order."""
    r = np.linspace(RI, RO, NR + 1)
    th = np.arange(NT) * 2 * np.pi / NT
    x = np.linspace(0, L, NX + 1)
    idx = lambda i, j, k: (k * NT + j % NT) * (NR + 1) + i  # noqa: E731
    kk, jj, ii = np.meshgrid(np.arange(NX + 1), np.arange(NT), np.arange(NR + 1), indexing="ij")
    nodes = np.stack([x[kk], r[ii] * np.cos(th[jj]), r[ii] * np.sin(th[jj])], -1).reshape(-1, 3)
    cells = []
    for k in range(NX):
        for j in range(NT):
            for i in range(NR):
                cells.append([idx(i, j, k), idx(i + 1, j, k), idx(i, j + 1, k), idx(i + 1, j + 1, k),
                              idx(i, j, k + 1), idx(i + 1, j, k + 1), idx(i, j + 1, k + 1), idx(i + 1, j + 1, k + 1)])
    return nodes, np.array(cells, np.int64)


def tube_owner(q):
    """Hex of the structured tube containing each point (-1 outside); exact for its planar
    faces (meridian planes, x planes and chord planes)."""
    dth = 2 * np.pi / NT
    th = np.mod(np.arctan2(q[:, 2], q[:, 1]), 2 * np.pi)
    j = np.minimum((th / dth).astype(np.int64), NT - 1)
    phi = (j + 0.5) * dth
    s = (q[:, 1] * np.cos(phi) + q[:, 2] * np.sin(phi)) / np.cos(0.5 * dth)
    fi = (s - RI) / ((RO - RI) / NR)
    fk = q[:, 0] / (L / NX)
    ok = (fi >= 0) & (fi < NR) & (fk >= 0) & (fk < NX)
    i = np.clip(fi.astype(np.int64), 0, NR - 1)
    k = np.clip(fk.astype(np.int64), 0, NX - 1)
    return np.where(ok, (k * NT + j) * NR + i, -1)


def density_cv(p):
    x = p[:, 0]
    r = np.hypot(p[:, 1], p[:, 2])
    nxb = int(L // BIN)
    nrb = int((RO - RI) // BIN)
    h, _, _ = np.histogram2d(x, r, bins=[nxb, nrb], range=[[0, nxb * BIN], [RI, RI + nrb * BIN]])
    re = RI + np.arange(nrb + 1) * BIN
    vol = np.pi * (re[1:] ** 2 - re[:-1] ** 2) * BIN
    dens = h / vol[None, :]
    return float(dens.std() / dens.mean()), int(h.size), float(h.mean())


def stats(p, d, cutoffs=(1.2, 1.5)):
    tree = cKDTree(p)
    nn, _ = tree.query(p, k=2)
    nn = nn[:, 1]
    out = {"agents": int(len(p)), "count_error_pct": 100 * (len(p) / PAPER_AGENTS - 1),
           "min_pair_distance_mm": float(nn.min()), "mean_nearest_mm": float(nn.mean()),
           "fraction_nearest_below_min_distance": float(np.mean(nn < d)),
           "fraction_overlapping_agents (nearest < 2r)": float(np.mean(nn < 2 * R))}
    for c in cutoffs:
        out[f"mean_neighbours_within_{c}x2r"] = 2.0 * len(tree.query_pairs(c * 2 * R, output_type="ndarray")) / len(p)
    cv, nb, mean = density_cv(p)
    out.update({"density_cv_0.32mm_bins": cv, "bins": nb, "mean_agents_per_bin": mean})
    return out


def largest_gap(p, lo, hi, inside, n=200000, seed=0):
    """Largest distance from random probe points (in [lo, hi] and inside) to the nearest agent."""
    q = np.random.default_rng(seed).uniform(lo, hi, (n, 3))
    q = q[inside(q)]
    d, _ = cKDTree(p).query(q)
    return float(d.max()), float(np.quantile(d, 0.999))


def _wall_gap(p):
    """Largest gap (max, 99.9 %) in the wall's interior, x in [0.5, 4.0], clear of both surfaces."""
    return largest_gap(p, [0.5, -RO, -RO], [4.0, RO, RO],
                       lambda q: tube_inside(q) & (np.hypot(q[:, 1], q[:, 2]) > RI + 0.05)
                       & (np.hypot(q[:, 1], q[:, 2]) < RO - 0.05))


def global_seeding():
    """Statistics of the global Poisson-disc seeding at three minimum distances."""
    glob = {}
    for factor in (1.70, ab.seeding.PAPER_DISTANCE_FACTOR, 1.76):
        d = factor * R
        t = time.perf_counter()
        p = ab.seed_poisson_disc(tube_inside, [0, -RO, -RO], [L, RO, RO], d, seed=0)
        dt = time.perf_counter() - t
        s = stats(p, d)
        s.update({"min_distance_mm": d, "min_distance_over_radius": factor, "seed_s": dt})
        if factor == ab.seeding.PAPER_DISTANCE_FACTOR:
            s["largest_gap_mm (max, 99.9%)"] = _wall_gap(p)
        glob[f"{factor:.2f}"] = s
        print("global", factor, s)
    return glob


def per_cell_seeding(res):
    """Per-cell seeding (paper): 8 x 64 x 36 hexes, owner = coupling.locate (the coupling's own
    point location); counts at 1.73 r (the global factor), 1.80 r and the per-cell default
    1.79 r into res, and the statistics of the default. Returns (points, cell, min distance)."""
    nodes, cells = paper_tube_mesh()
    lo = nodes[cells].min(axis=1)
    hi = nodes[cells].max(axis=1)

    def owner(q):
        return locate(nodes, cells, q)[0]

    counts = {}
    for factor in (ab.seeding.PAPER_DISTANCE_FACTOR, 1.80):
        t = time.perf_counter()
        pp, _ = ab.seed_per_cell(lo, hi, owner, factor * R, seed=0)
        counts[f"{factor:.2f}"] = {"agents": int(len(pp)), "count_error_pct": 100 * (len(pp) / PAPER_AGENTS - 1),
                                   "seed_s": time.perf_counter() - t}
        print("per cell", factor, counts[f"{factor:.2f}"])
        del pp
    d = ab.default_min_distance(R, seeding="per_cell")
    t = time.perf_counter()
    p, cell = ab.seed_per_cell(lo, hi, owner, d, seed=0)
    dt = time.perf_counter() - t
    counts[f"{d / R:.2f}"] = {"agents": int(len(p)), "count_error_pct": 100 * (len(p) / PAPER_AGENTS - 1), "seed_s": dt}
    res["per_cell_count_vs_min_distance"] = counts
    s = stats(p, d)
    s.update({"min_distance_mm": d, "min_distance_over_radius": d / R, "cells": len(cells), "seed_s": dt,
              "agents_per_s": len(p) / dt, "owner": "coupling.locate on coupling.meshes.paper_tube_mesh"})
    pairs = cKDTree(p).query_pairs(d, output_type="ndarray")
    s["pairs_closer_than_min_distance"] = int(len(pairs))
    s["of_which_across_cell_interfaces"] = int((cell[pairs[:, 0]] != cell[pairs[:, 1]]).sum())
    s["largest_gap_mm (max, 99.9%)"] = _wall_gap(p)
    res["per_cell"] = s
    print("per cell", s)
    return p, cell, d


def chunk_stats(pos, inner, qc, d):
    """Nearest-neighbour, overlap, interface and gap statistics of the chunk's interior
    agents (inner (M,) bool; qc (M,) their FE cells; d the minimum distance, mm)."""
    tr = cKDTree(pos)
    nn, _ = tr.query(pos[inner], k=2)
    nn = nn[:, 1]
    pr = tr.query_pairs(d, output_type="ndarray")
    pr = pr[inner[pr[:, 0]] & inner[pr[:, 1]]]
    lo_, hi_ = pos[inner].min(0), pos[inner].max(0)
    probe = np.random.default_rng(1).uniform(lo_, hi_, (100000, 3))
    probe = probe[tube_inside(probe)]
    dd, idx = tr.query(probe)
    probe_ok = inner[idx]
    return {"min_nearest_mm": float(nn.min()), "mean_nearest_mm": float(nn.mean()),
            "fraction_nearest_below_min_distance": float(np.mean(nn < d)),
            "fraction_overlapping (nearest < 2r)": float(np.mean(nn < 2 * R)),
            "pairs_below_min_distance_per_agent": float(len(pr) / inner.sum()),
            "across_interfaces_per_agent": float(np.sum(qc[pr[:, 0]] != qc[pr[:, 1]]) / inner.sum()),
            "largest_gap_mm": float(dd[probe_ok].max()),
            "gap_99.9pct_mm": float(np.quantile(dd[probe_ok], 0.999))}


def chunk_equilibration(p, cell, d):
    """Equilibrate a chunk of the per-cell wall: x in [1.5, 2.5], theta in [0, 0.6] rad;
    agents within 3r of the chunk's cut faces fixed (they stand for the surrounding wall)."""
    th = np.arctan2(p[:, 2], p[:, 1])
    sel = (p[:, 0] > 1.5) & (p[:, 0] < 2.5) & (th > 0) & (th < 0.6)
    q, qc = p[sel], cell[sel]
    tis = ab.make_tissue(q, R, cutoff=1.5)
    qc = qc[tis.order]
    x, thq = tis.positions[:, 0], np.arctan2(tis.positions[:, 2], tis.positions[:, 1])
    rq = np.hypot(tis.positions[:, 1], tis.positions[:, 2])
    edge = (x < 1.5 + 3 * R) | (x > 2.5 - 3 * R) | (thq * rq < 3 * R) | ((0.6 - thq) * rq < 3 * R)
    tis.mobile[edge] = False
    inner = ~edge & (x > 1.5 + 8 * R) & (x < 2.5 - 8 * R) & (thq * rq > 8 * R) & ((0.6 - thq) * rq > 8 * R)
    before = chunk_stats(tis.positions, inner, qc, d)
    field = ab.ForceField([0.05, 0, 0, 0, 0, 180.0])
    rep = ab.equilibrate(tis, field, tol=1e-3, max_iterations=20000)
    after = chunk_stats(tis.positions, inner, qc, d)
    return {"agents": tis.n_agents, "fixed_edge_agents": int(edge.sum()), "measured_interior_agents": int(inner.sum()),
            "field": "ISR3D media c1=0.05, c6=180 MPa, B=0.2, cutoff 1.5, contact rest",
            "before": before, "after": after, "report": rep.as_dict()}


def main():
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    res = {"machine": {"nproc": os.cpu_count(), "numba_threads": numba.get_num_threads(), "commit": head},
           "vessel": {"length_mm": L, "inner_radius_mm": RI, "outer_radius_mm": RO, "agent_radius_mm": R,
                      "paper_agents": PAPER_AGENTS}}
    res["global"] = global_seeding()
    p, cell, d = per_cell_seeding(res)
    res["per_cell_chunk_equilibration"] = chunk_equilibration(p, cell, d)
    print("chunk", res["per_cell_chunk_equilibration"])
    write_text("results/ab_seeding_stats.json", json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
