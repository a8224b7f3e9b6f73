"""Benchmarks of ab_models on the paper's vessel (L 4.5 mm, radii 1.26-2.32 mm, r 0.015 mm).

Writes results/bench_ab.json. Run: OPENBLAS_NUM_THREADS=1 .venv/bin/python -m multiscale.experiments.bench_ab
(first run includes Numba compilation; timings are taken after a warm-up).

What is counted for "pair interactions/s": one force evaluation visits every entry of the
tissue neighbour list (bonds + all non-bonded pairs within r_i + r_j + skin), each
undirected pair from both sides (each agent sums its own neighbours; no atomics). We report
entries/s (directed pair evaluations), undirected pairs/s (half of that) and
force-producing undirected pairs/s (bonded or overlapping). Timed: (a) the force kernel
alone (tissue_forces, incl. the skin check), (b) one full FIRE iteration of equilibrate
(forces fused with the reductions and the skin check + velocity update + move +
convergence/blow-up checks), averaged over 30 iterations; (c) the previous kernel
(int64 merged list with per-entry rest/coefficient row, kernels.forces_csr) on the same
tissue in the same run, for a before/after under the same machine load; (d) the
previous round's two-pass neighbour-list builder and the previous bond step of
make_tissue (cKDTree.query_pairs + lexsort CSR) in the same run; (e) follow_trajectory
with a smooth 2 % radial dilation (the FE-like increment), 4 substeps x 10 relaxation
steps, with the neighbour-list rebuild count (the skin check is relative to the
prescribed motion; an absolute check would rebuild on every substep).
Bonds: cutoff 1.5 (R_i + R_j), the default the lead is switching to.
Also timed (this round): (f) the chunk-split half list (neighbours.split_neighbour_list,
kernels.forces_half_fast: every pair inside one of the 64 fixed agent blocks evaluated once,
pairs across blocks from both sides) against forces_nl_fast on the same state, both with the
integrators' fused sums; (g) the FIRE step alone: fused single pass (ik.fire_step, used when
the step cap is provably inactive) vs update + move; "force + step" = kernel with sums + one
step, without neighbour-list rebuilds (rebuilds are reported separately); how many of the 30
FIRE iterations took the fused path; (h) the traversal floor: forces_nl_fast's loop with
the bond arithmetic removed (same loads, non-bonded rows, sums and stores; a diagnostic
kernel defined here), i.e. what the loop costs before any force is computed, and the
contact kernel on one thread (two-thread speed-up); (i) the SELL kernel (ab_models.sell,
what dynamics routes the uniform-radius, one-coefficient-set case to) in both rest-length
modes, its layout build, and "force + step" with it (the headline figure), and the shipped
scenes' model (rest length "initial", compression, volumetric term) on SELL (the volumetric
pass ab_models.sell.volumetric_terms_sell + the kernel with the term, what dynamics runs since
session 7) against the CSR pass + forces_nl_fast_rest. Items (f)-(i) are
timed in 7 interleaved blocks, each variant's time being the median over the blocks of its
fastest of 5 calls in the block (the machine's run-to-run swings are larger than the differences
between kernels; the minimum within a block drops transient slowdowns). CPU times (time.process_time, all threads) are given
next to wall times: the 2 cores are shared with other engineers, load averages at start and
end are recorded.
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
from ab_models.kernels import FASTMATH, NCHUNK, _agent_stats, _repulsion_row, _store_part

_NO_Q = np.zeros((1, 10))  # the kernel benchmarks run without the volumetric term (ab_models.volumetric)

L, RI, RO, R = 4.5, 1.26, 2.32, 0.015
PAPER_AGENTS = 1767269
CUTOFF = 1.5


def tube_inside(q):
    r2 = q[:, 1] ** 2 + q[:, 2] ** 2
    return (r2 >= RI * RI) & (r2 <= RO * RO) & (q[:, 0] >= 0) & (q[:, 0] <= L)


def machine():
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    return {"nproc": os.cpu_count(), "numba_threads": numba.get_num_threads(), "commit": head,
            "loadavg_at_start": os.getloadavg(), "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "python": sys.version.split()[0], "numba": numba.__version__,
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


def bench_per_cell():
    """Per-cell seeding on the paper's 8 x 64 x 36 hex tube, owner = coupling.locate."""
    from coupling import locate
    from coupling.meshes import paper_tube_mesh
    nodes, cells = paper_tube_mesh()
    lo = nodes[cells].min(axis=1)
    hi = nodes[cells].max(axis=1)

    def owner(q):
        return locate(nodes, cells, q)[0]

    d = ab.default_min_distance(R, seeding="per_cell")
    ab.seed_per_cell(lo[:20], hi[:20], owner, d)  # warm-up
    t0 = time.perf_counter()
    p, _ = ab.seed_per_cell(lo, hi, owner, d, seed=0)
    dt = time.perf_counter() - t0
    return {"cells": len(cells), "min_distance_mm": d, "min_distance_over_radius": d / R, "agents": len(p),
            "count_error_pct": 100 * (len(p) / PAPER_AGENTS - 1), "seed_s (incl. locate)": dt,
            "agents_per_s": len(p) / dt}


def _timed(fn, n, best=False):
    """(wall, cpu) s of one call of fn: the median of n calls, or with ``best`` the fastest
    (the machine's noise only ever adds time)."""
    wall, cpu = [], []
    for _ in range(n):
        a = time.perf_counter()
        b = time.process_time()
        fn()
        wall.append(time.perf_counter() - a)
        cpu.append(time.process_time() - b)
    pick = np.min if best else np.median
    return float(pick(wall)), float(pick(cpu))


@numba.njit(parallel=True, fastmath=FASTMATH)
def _traversal_floor(pos, rad, ptr, nbr, bptr, uniform, b, v, mobile, x0, out, part):
    """forces_nl_fast's traversal with the bond arithmetic removed (w = 1 per bond entry;
    same neighbour loads, non-bonded Hertz rows, per-agent sums and stores): the time that
    loop takes before any force is computed. Benchmark-only diagnostic, not a force."""
    m = pos.shape[0]
    size = (m + NCHUNK - 1) // NCHUNK
    s0 = 2.0 * rad[0]
    reff0 = 0.25 * s0
    for c in numba.prange(NCHUNK):
        p_fv = 0.0
        p_ff = 0.0
        p_vv = 0.0
        p_fm = 0.0
        p_dx = 0.0
        p_vm = 0.0
        for i in range(c * size, min(m, (c + 1) * size)):
            xi = pos[i, 0]
            yi = pos[i, 1]
            zi = pos[i, 2]
            e0 = ptr[i]
            nb = bptr[i + 1] - bptr[i]
            fx = 0.0
            fy = 0.0
            fz = 0.0
            for e in range(e0, e0 + nb):
                j = nbr[e]
                fx += pos[j, 0] - xi
                fy += pos[j, 1] - yi
                fz += pos[j, 2] - zi
            fx, fy, fz = _repulsion_row(e0 + nb, ptr[i + 1], xi, yi, zi, rad[i], pos, rad, nbr, uniform, s0, reff0, b,
                                        fx, fy, fz)
            out[i, 0] = fx
            out[i, 1] = fy
            out[i, 2] = fz
            p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, fx, fy, fz, xi, yi, zi, v, mobile, x0,
                                                             p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
        _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)


def bench_half_and_step(tissue, field):
    """(f), (g), (h) of the module docstring, on the current state (interleaved runs)."""
    from ab_models import kernels
    from ab_models.neighbours import split_neighbour_list
    nl = neighbour_list(tissue)
    m = tissue.n_agents
    t = time.perf_counter()
    hptr, hmid, hnbr = split_neighbour_list(nl.ptr, nl.nbr, tissue.bond_ptr, kernels.NCHUNK)
    t_split = time.perf_counter() - t
    table = field.pair_table(1)
    v = np.zeros((m, 3))
    mob = np.ascontiguousarray(tissue.mobile)
    f1 = np.empty((m, 3))
    f2 = np.empty((m, 3))
    part = np.zeros((kernels.NCHUNK, 6))

    def full():
        kernels.forces_nl_fast(tissue.positions, tissue.radius, nl.ptr, nl.nbr, tissue.bond_ptr, tissue.bond_rest,
                               tissue.layer, table, 1, field.B, True, False, False, _NO_Q, tissue.reference, True, True, v,
                               mob, nl.x0, f1, part)

    # the shipped scenes' model: rest length "initial", bonds resisting compression, and the
    # volumetric term (ab_models.volumetric, K = 1 MPa): its per-agent pass, then the kernel
    from ab_models import volumetric
    qbuf = np.empty((m, 10))
    f3 = np.empty((m, 3))  # the shipped-model variants write here (f1, f2: the half/full comparison)
    vol_agent = 0.8 * (2 * float(tissue.radius[0])) ** 3  # order of the wall volume per agent (timing only)

    def full_initial():
        kernels.forces_nl_fast_rest(tissue.positions, tissue.radius, nl.ptr, nl.nbr, tissue.bond_ptr, tissue.bond_rest,
                               tissue.layer, table, 1, field.B, False, True, False, _NO_Q, tissue.reference, True,
                               True, v, mob, nl.x0, f3, part)

    def vol_terms():
        volumetric.agent_terms(tissue.positions, tissue.reference, tissue.bond_ptr, tissue.bond_nbr, 1.0, vol_agent,
                               out=qbuf)

    def full_vol():
        kernels.forces_nl_fast_rest(tissue.positions, tissue.radius, nl.ptr, nl.nbr, tissue.bond_ptr, tissue.bond_rest,
                               tissue.layer, table, 1, field.B, False, True, True, qbuf, tissue.reference, True,
                               True, v, mob, nl.x0, f3, part)

    def halfk():
        kernels.forces_half_fast(tissue.positions, tissue.radius, hptr, hmid, hnbr, table, field.B, True, v, mob,
                                 nl.x0, f2, part)
    x = tissue.positions.copy()  # the step benchmarks move a copy
    vv = np.zeros((m, 3))

    def step_fused():
        ik.fire_step(x, vv, f1, mob, 0.0, 0.1, 0.0, False)

    def step_two_pass():
        vmax2 = ik.fire_update(x, vv, f1, mob, 0.0, 0.1, 0.0, False)
        ik.fire_move(x, vv, mob, 0.0, 1.0)
    f4 = np.empty((m, 3))

    def floor():
        _traversal_floor(tissue.positions, tissue.radius, nl.ptr, nl.nbr, tissue.bond_ptr, True, field.B, v, mob,
                         nl.x0, f4, part)

    def full_one_thread():
        numba.set_num_threads(1)
        try:
            full()
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    # (i) the SELL layout (both rest-length modes) and kernel
    from ab_models import sell
    t = time.perf_counter()
    sl = sell.sell_layout(nl.ptr, nl.nbr, tissue.bond_ptr)
    t_sell = time.perf_counter() - t
    t = time.perf_counter()
    slr = sell.sell_layout(nl.ptr, nl.nbr, tissue.bond_ptr, tissue.bond_rest)
    t_sell_rest = time.perf_counter() - t
    f5 = np.empty((m, 3))
    part5 = np.zeros((kernels.NCHUNK, 6))
    s0 = 2.0 * float(tissue.radius[0])

    def sellk():
        sell.forces_sell(tissue.positions, tissue.radius, sl.sptr, sl.snbr, s0, sl.agent, sl.window, sl.lanes, table,
                         field.B, False, True, v, mob, nl.x0, None, None, f5, part5)

    def sell_initial():
        sell.forces_sell(tissue.positions, tissue.radius, slr.sptr, slr.snbr, slr.srest, slr.agent, slr.window,
                         slr.lanes, table, field.B, True, True, v, mob, nl.x0, None, None, f3, part)
    qbuf2 = np.empty((m, 10))

    def sell_vol_terms():
        sell.volumetric_terms_sell(tissue.positions, tissue.reference, slr.sptr, slr.snbr, slr.agent, slr.lanes,
                                   vol_agent, volumetric.SPAN_MIN, qbuf2)

    def sell_vol():
        sell.forces_sell(tissue.positions, tissue.radius, slr.sptr, slr.snbr, slr.srest, slr.agent, slr.window,
                         slr.lanes, table, field.B, True, True, v, mob, nl.x0, qbuf2, tissue.reference, f6, part)
    f6 = np.empty((m, 3))
    for fn in (full, halfk, step_fused, step_two_pass, full_initial, vol_terms, full_vol, floor, full_one_thread, sellk,
               sell_initial, sell_vol_terms, sell_vol):
        fn()
    # each kernel right after the fused step (what precedes it in a FIRE iteration); the one-thread
    # run last (after it the pool's second thread has to wake up again)
    variants = {"full": full, "fused": step_fused, "sell": sellk, "fused2": step_fused, "initial": full_initial,
                "fused3": step_fused, "sell_initial": sell_initial, "half": halfk, "two": step_two_pass,
                "vol_terms": vol_terms, "vol": full_vol, "sell_vol_terms": sell_vol_terms, "fused4": step_fused,
                "sell_vol": sell_vol, "floor": floor, "one_thread": full_one_thread}
    res = {k: [] for k in variants}
    for _ in range(7):  # interleaved blocks: the same load for every variant; per block the fastest of 5
        for k, fn in variants.items():
            res[k].append(_timed(fn, 5, best=True))
    med = {k: (float(np.median([a for a, _ in r])), float(np.median([c for _, c in r]))) for k, r in res.items()}
    e = nl.n_entries
    he = int(hptr[-1])
    cross = int((hptr[1:] - hmid).sum())
    return {"split_list_build_s": t_split, "split_list_entries": he, "split_list_cross_block_entries": cross,
            "half_kernel_pair_evaluations": he, "full_kernel_pair_evaluations": e,
            "half_vs_full_max_rel_diff": float(np.abs(f1 - f2).max() / np.abs(f1).max()),
            "nl_fast_kernel_with_sums_s": med["full"][0], "nl_fast_kernel_with_sums_cpu_s": med["full"][1],
            "half_kernel_with_sums_s": med["half"][0], "half_kernel_with_sums_cpu_s": med["half"][1],
            "fire_step_fused_s": med["fused"][0], "fire_step_fused_cpu_s": med["fused"][1],
            "fire_step_two_pass_s": med["two"][0], "fire_step_two_pass_cpu_s": med["two"][1],
            "force_plus_step_s (nl_fast kernel with sums + fused step, no rebuild)": med["full"][0] + med["fused"][0],
            "force_plus_step_cpu_s": med["full"][1] + med["fused"][1],
            "nl_fast_rest_kernel_initial_rest_odd_s": med["initial"][0],
            "traversal_floor_s (nl_fast loop with sums, bond arithmetic removed)": med["floor"][0],
            "traversal_floor_plus_step_directed_entries_per_s": e / (med["floor"][0] + med["fused"][0]),
            "nl_fast_kernel_with_sums_one_thread_s": med["one_thread"][0],
            "nl_fast_two_thread_speedup": med["one_thread"][0] / med["full"][0],
            "volumetric_terms_pass_s": med["vol_terms"][0],
            "nl_fast_rest_kernel_initial_rest_odd_volumetric_s": med["vol"][0],
            "shipped_model_force_plus_step_s (csr: volumetric pass + kernel + fused step)":
                med["vol_terms"][0] + med["vol"][0] + med["fused"][0],
            "sell_layout_build_s (contact rest)": t_sell,
            "sell_layout_build_s (initial rest)": t_sell_rest,
            "sell_entries (incl. padding)": sl.n_entries, "sell_padding_pct": 100.0 * (sl.n_entries / e - 1),
            "sell_vs_nl_fast_max_rel_diff": float(np.abs(f5 - f1).max() / np.abs(f1).max()),
            "sell_kernel_with_sums_s": med["sell"][0], "sell_kernel_with_sums_cpu_s": med["sell"][1],
            "sell_over_nl_fast_time": med["sell"][0] / med["full"][0],
            "sell_kernel_initial_rest_odd_s": med["sell_initial"][0],
            "sell_initial_over_nl_fast_rest_time": med["sell_initial"][0] / med["initial"][0],
            "force_plus_step_s (sell kernel with sums + fused step, no rebuild)": med["sell"][0] + med["fused"][0],
            "force_plus_step_cpu_s (sell)": med["sell"][1] + med["fused"][1],
            "sell_volumetric_terms_pass_s": med["sell_vol_terms"][0],
            "sell_volumetric_terms_vs_csr_max_rel_diff": float(np.abs(qbuf2 - qbuf).max() / np.abs(qbuf).max()),
            "sell_kernel_initial_rest_odd_volumetric_s": med["sell_vol"][0],
            "sell_volumetric_vs_nl_fast_rest_max_rel_diff": float(np.abs(f6 - f3).max() / np.abs(f3).max()),
            "shipped_model_force_plus_step_s (sell: volumetric pass + kernel + fused step; what dynamics runs)":
                med["sell_vol_terms"][0] + med["sell_vol"][0] + med["fused"][0],
            "shipped_model_sell_over_csr_time": (med["sell_vol_terms"][0] + med["sell_vol"][0] + med["fused"][0])
                / (med["vol_terms"][0] + med["vol"][0] + med["fused"][0])}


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
    c0 = time.process_time()
    pts = ab.seed_poisson_disc(tube_inside, [0, -RO, -RO], [L, RO, RO], d, seed=0)
    t_seed = time.perf_counter() - t0
    c_seed = time.process_time() - c0
    t1 = time.perf_counter()
    tissue = ab.make_tissue(pts, R, cutoff=CUTOFF)
    t_bond = time.perf_counter() - t1
    res["vessel_seeding"] = {"min_distance_mm": d, "agents": len(pts), "paper_agents": PAPER_AGENTS,
                             "count_error_pct": 100 * (len(pts) / PAPER_AGENTS - 1), "seed_s": t_seed,
                             "seed_cpu_s (all threads)": c_seed,
                             "agents_per_s": len(pts) / t_seed, "make_tissue_s (morton sort + Numba cell-list bond CSR)": t_bond,
                             "seeded_and_bonded_s": t_seed + t_bond, "bonds": tissue.n_bonds}
    # the previous bond step (cKDTree pairs + lexsorted CSR), same points, same load
    from scipy.spatial import cKDTree
    from ab_models.neighbours import pairs_to_csr
    t1 = time.perf_counter()
    pq = np.ascontiguousarray(pts[tissue.order])
    pairs = cKDTree(pq).query_pairs(CUTOFF * 2.0 * R, output_type="ndarray").astype(np.int64)
    dd = np.linalg.norm(pq[pairs[:, 0]] - pq[pairs[:, 1]], axis=1)
    pairs = pairs[dd < CUTOFF * 2.0 * R]
    pairs.sort(axis=1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    optr, onbr, _ = pairs_to_csr(len(pq), pairs, [np.full(len(pairs), 2 * R)])
    res["vessel_seeding"]["previous_bond_step_s (cKDTree + lexsort CSR)"] = time.perf_counter() - t1
    res["vessel_seeding"]["previous_bond_step_identical"] = bool(np.array_equal(optr, tissue.bond_ptr)
                                                                 and np.array_equal(onbr, tissue.bond_nbr))
    del pts, pq, pairs, dd, optr, onbr
    res["per_cell_seeding"] = bench_per_cell()
    field = ab.ForceField([0.05, 0, 0, 0, 0, 180.0])
    t2 = time.perf_counter()
    nl = neighbour_list(tissue)
    t_nl = time.perf_counter() - t2
    fbuf = np.empty_like(tissue.positions)
    ab.tissue_forces(tissue, field, out=fbuf)
    times = []
    for _ in range(15):
        ts = time.perf_counter()
        ab.tissue_forces(tissue, field, out=fbuf)
        times.append(time.perf_counter() - ts)
    tforce = float(np.median(times))
    # full FIRE iterations (from rest: the bench tissue is the seeded, unrelaxed one)
    n_it = 30
    fused = [0]
    _fire_step = ik.fire_step

    def counting_fire_step(*a):
        fused[0] += 1
        return _fire_step(*a)
    ik.fire_step = counting_fire_step
    rep = ab.equilibrate(tissue, field, tol=1e-12, max_iterations=n_it)
    ik.fire_step = _fire_step
    t_fire = rep.wall_s / n_it
    nl = tissue._nlist
    half = bench_half_and_step(tissue, field)
    # the previous kernel on the same tissue (before/after under the same load)
    from ab_models import kernels
    from ab_models.neighbours import merged_neighbour_list
    src = np.repeat(np.arange(tissue.n_agents, dtype=np.int64), np.diff(tissue.bond_ptr))
    t3 = time.perf_counter()
    optr, onbr, orest, orow = merged_neighbour_list(tissue.positions, tissue.radius, nl.skin, tissue.bond_ptr,
                                                    tissue.bond_nbr, tissue.bond_rest, np.zeros(len(src), np.int64))
    t_nl_old = time.perf_counter() - t3
    from ab_models.neighbours import tissue_neighbour_list, tissue_neighbour_list_2p
    t4 = time.perf_counter()
    tissue_neighbour_list_2p(tissue.positions, tissue.radius, nl.skin, tissue.bond_ptr, tissue.bond_nbr)
    t_nl_2p = time.perf_counter() - t4
    t4 = time.perf_counter()
    tissue_neighbour_list(tissue.positions, tissue.radius, nl.skin, tissue.bond_ptr, tissue.bond_nbr)
    t_nl_1p = time.perf_counter() - t4
    table = field.pair_table(1)
    old = []
    for _ in range(8):
        ts = time.perf_counter()
        kernels.forces_csr(tissue.positions, tissue.radius, optr, onbr, orest, orow, table, field.B, True, False, False, _NO_Q,
                           tissue.reference, fbuf)
        old.append(time.perf_counter() - ts)
    t_old = float(np.median(old))
    del optr, onbr, orest, orow
    # force-producing pairs (bonded or overlapping) at this state
    srcn = np.repeat(np.arange(tissue.n_agents), np.diff(nl.ptr))
    dd = np.linalg.norm(tissue.positions[nl.nbr] - tissue.positions[srcn], axis=1)
    bonded = np.zeros(nl.n_entries, bool)
    rows = np.repeat(nl.ptr[:-1], np.diff(tissue.bond_ptr)) + (np.arange(len(tissue.bond_nbr)) - np.repeat(tissue.bond_ptr[:-1], np.diff(tissue.bond_ptr)))
    bonded[rows] = True
    active = int(np.count_nonzero(bonded | (dd < tissue.radius[srcn] + tissue.radius[nl.nbr])) // 2)
    del srcn, dd, bonded, rows
    e = nl.n_entries
    # follow_trajectory: smooth 2 % radial dilation (FE-like increment)
    inc = np.zeros_like(tissue.positions)
    inc[:, 1:] = 0.02 * tissue.positions[:, 1:]
    builds0 = tissue._nlist.builds
    trep = ab.follow_trajectory(tissue, field, inc, substeps=4, relax_iterations=10)
    t_traj = trep.wall_s
    traj = {"increment": "u = 0.02 (0, y, z) mm (2 % radial dilation)", "substeps": 4, "relax_iterations": 10,
            "force_evaluations": trep.iterations + 4, "wall_s": t_traj,
            "s_per_force_evaluation": t_traj / (trep.iterations + 4),
            "neighbour_rebuilds": tissue._nlist.builds - builds0,
            "rebuilds_with_absolute_skin_check (max |increment|/substeps > skin/2)":
                int(4 * (np.sqrt((inc ** 2).sum(1).max()) / 4 > 0.5 * tissue._nlist.skin))}
    res["follow_trajectory"] = traj
    res["force_step"] = {"agents": tissue.n_agents, "bond_cutoff": CUTOFF, "bonds": tissue.n_bonds,
                         "neighbour_entries (directed)": e, "undirected_pairs": e // 2,
                         "non_bonded_entries": int(nl.n_contact.sum()),
                         "neighbour_list_build_s (first, raw seeded state)": t_nl,
                         "neighbour_list_build_s (after 30 FIRE iterations)": t_nl_1p,
                         "previous_round_two_pass_neighbour_list_build_s (same state)": t_nl_2p,
                         "force_kernel_s": tforce,
                         "force_kernel_directed_evaluations_per_s": e / tforce,
                         "force_kernel_undirected_pairs_per_s": 0.5 * e / tforce,
                         "fire_iteration_s": t_fire, "fire_iterations_timed": n_it,
                         "fire_directed_evaluations_per_s": e / t_fire,
                         "fire_undirected_pairs_per_s": 0.5 * e / t_fire,
                         "fire_neighbour_rebuilds": rep.neighbour_rebuilds,
                         "force_producing_undirected_pairs": active,
                         "previous_kernel_s (forces_csr, int64 merged list)": t_old,
                         "previous_kernel_directed_evaluations_per_s": e / t_old,
                         "previous_neighbour_list_build_s": t_nl_old,
                         "fire_iterations_in_15_min": 900.0 / t_fire,
                         "fire_iterations_with_fused_step (of 30)": fused[0]}
    hs = half
    fs = hs["force_plus_step_s (nl_fast kernel with sums + fused step, no rebuild)"]
    hs["force_plus_step_directed_entries_per_s (nl_fast)"] = e / fs
    hs["force_plus_step_undirected_pairs_per_s (nl_fast)"] = 0.5 * e / fs
    fs = hs["force_plus_step_s (sell kernel with sums + fused step, no rebuild)"]
    hs["force_plus_step_directed_entries_per_s"] = e / fs
    hs["force_plus_step_undirected_pairs_per_s"] = 0.5 * e / fs
    res["force_step"]["this_round"] = hs
    nbytes = sum(getattr(tissue, k).nbytes for k in ("positions", "reference", "radius", "layer", "mobile",
                                                     "bond_ptr", "bond_nbr", "bond_rest", "order"))
    nbytes_nl = nl.ptr.nbytes + nl.nbr.nbytes + nl.n_contact.nbytes + nl.x0.nbytes
    sl = tissue._nlist.sell_list(tissue, False)  # the layout in use (contact rest), not a new one
    nbytes_sell = sl.sptr.nbytes + sl.snbr.nbytes + sl.agent.nbytes
    res["memory"] = {"tissue_arrays_gib": nbytes / 2 ** 30, "neighbour_list_gib": nbytes_nl / 2 ** 30,
                     "sell_copy_gib (contact rest; + srest in rest mode)": nbytes_sell / 2 ** 30,
                     "sell_srest_gib (rest mode 'initial' only)": sl.n_entries * 8 / 2 ** 30,
                     "process_peak_rss_gib (incl. seeding and cKDTree transients)":
                         resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20}
    res["machine"]["loadavg_at_end"] = os.getloadavg()
    before = "results/bench_ab_before.json"
    if os.path.exists(before):
        res["before_this_round"] = {"file": before, "note": "same script at the previous commit (see its machine block)"}
    out = "results/bench_ab.json"
    write_text_atomic(out, json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
