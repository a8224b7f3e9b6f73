"""Scaling benchmarks of every stage of the pipeline, with fitted power-law exponents.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m multiscale.experiments.benchmarks
        [--quick] [--out results/benchmarks.json] [--stages seeding,bonds,...]
        [--max-agents N] [--max-dofs N] [--fe-solvers lagged_lu,mumps,gamg,...]

Stages (time of one call; size; rate = size / time):

* seeding        ab_models.seed_poisson_disc of the paper's vessel (L 4.5 mm, radii
                 1.26-2.32 mm) at agent radius r (min distance default_min_distance(r)),
                 r = 0.08 ... 0.015 mm, i.e. ~1.2e4 ... 1.77e6 agents;
* bonds          ab_models.make_tissue (Morton sort + bond CSR, cutoff 1.5 (R_i + R_j));
* forces         ab_models.tissue_forces with an ab_models.NeighbourList kept across calls
                 (the first call, incl. the list's build, is reported beside);
* fire           one FIRE iteration: ab_models.equilibrate(max_iterations=n) / n;
* locate         coupling.locate of the agents in the paper's 8 x 64 x 36 hex mesh
                 (coupling.build_interpolation, locate + W, reported beside);
* interpolation  TrilinearInterpolation.apply: W times one load step's nodal displacement;
* fe_newton      seconds per Newton iteration of the default FE pressurisation
                 (fe_models.run_pressurization in a subprocess, bench_fe.run_case: 5 load
                 steps, kappa/mu = 1000, fixed ends, solver.linear "auto" or --fe-linear) on tube meshes of
                 4.3e3 ... 2.6e5 dofs: the whole solve time / Newton iterations, i.e. incl.
                 the amortised factorisations; its parts are reported and fitted too.

The public package functions are called, so the benchmark measures whatever
implementation is installed. Numba JIT is warmed up on a small problem first; each time
is the best of at least 3 calls (more for calls under 0.5 s; the count is in each row). Every row
carries os.getloadavg() at the time: the 2-core machine is shared, timings are
pessimistic. The exponent p of time ~ size^p is a least-squares fit on log-log over the
ladder (and, beside it, over the upper half of the ladder, where fixed overheads matter
least).

``--fe-solvers`` adds a solver study: each listed variant (see FE_VARIANTS: the solver's
linear solvers and benchmark-only PETSc tunings of them) on the FE ladder, measured
on the first load step of the ramp only (pressure 13.332/5 kPa, one step: the full
pressurisation with the AMG solvers would take hours at 2.6e5 dofs); the per-iteration
cost then includes one setup per ~5 iterations, more than the full ramp's 2 per ~25.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from multiscale.atomic import save_figure, write_json, write_text

STAGES = ("seeding", "bonds", "forces", "fire", "locate", "interpolation", "fe_newton")
AGENT_STAGES = STAGES[:6]
TARGET = {"agents": 1.15, "fe": 1.3}
PAPER_AGENTS = 1_767_269
PAPER_RADIUS = 0.015
AGENT_RADII = (0.08, 0.056, 0.04, 0.028, 0.02, 0.015)
QUICK_RADII = (0.16, 0.12, 0.09)
BOND_CUTOFF = 1.5
BOND_COEFFICIENTS = [0.05, 0.0, 0.0, 0.0, 0.0, 180.0]   # default scene's bond c_k, MPa
FIRE_ITERATIONS = 10
FE_QUICK_SIZES = ((1, 12, 5), (2, 16, 9))
FIRST_STEP_KPA = 13.332 / 5
# name -> (solver.linear, PETSc options under the KSP prefix; benchmark-only tuning)
FE_VARIANTS = {
    "lagged_lu": ("lagged_lu", {}),
    "mumps": ("mumps", {}),
    "gamg": ("gamg", {}),
    "gmg": ("gmg", {}),
    "lagged_lu_metis": ("lagged_lu", {"mat_mumps_icntl_7": 5}),
    "lagged_lu_pord": ("lagged_lu", {"mat_mumps_icntl_7": 4}),
    "lagged_lu_blr": ("lagged_lu", {"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": 1e-4}),
    "lagged_lu_blr_metis": ("lagged_lu", {"mat_mumps_icntl_7": 5, "mat_mumps_icntl_35": 2,
                                          "mat_mumps_cntl_7": 1e-4}),
    "gamg_sor": ("gamg", {"pc_gamg_threshold": 0.05, "mg_levels_ksp_type": "richardson",
                          "mg_levels_pc_type": "sor", "mg_levels_ksp_max_it": 2}),
    "gamg_nosmooth": ("gamg", {"pc_gamg_agg_nsmooths": 0, "pc_gamg_threshold": 0.0,
                               "mg_levels_ksp_max_it": 4}),
}


# ----------------------------------------------------------------------------- helpers
def git_info():
    def git(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, check=True,
                                  cwd=Path(__file__).resolve().parent).stdout.strip()
        except Exception:
            return None
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": git("rev-parse", "HEAD"), "branch": git("rev-parse", "--abbrev-ref", "HEAD"),
            "dirty": None if status is None else bool(status),
            "dirty_files": None if not status else status.splitlines()}


def machine_info():
    import numba
    info = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "nproc": os.cpu_count(), "numba_threads": numba.get_num_threads(),
            "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
            "env": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                   "NUMBA_NUM_THREADS")},
            "loadavg_at_start": list(os.getloadavg()),
            "note": "2 cores shared with other engineers' jobs while this runs: timings are "
                    "pessimistic (each row carries the load average when it was taken)"}
    try:
        with open("/proc/meminfo") as f:
            info["mem_total_gib"] = int(f.readline().split()[1]) / 2 ** 20
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


def best_of(f, repeat, budget_s=0.5, max_calls=30):
    """(best wall time, result of the last call): at least ``repeat`` calls, more while the
    calls so far took less than ``budget_s`` (small problems: with the cores shared, a
    Numba parallel region can wait for a busy core, so short calls need more samples)."""
    times, out = [], None
    while len(times) < max(1, repeat) or (sum(times) < budget_s and len(times) < max_calls):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def fit_power_law(sizes, times):
    """Least-squares exponent p and prefactor of time = c size^p on log-log."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.asarray(times, float))
    if len(x) < 2:
        return None
    p, c = np.polyfit(x, y, 1)
    return {"exponent": float(p), "prefactor": float(np.exp(c))}


def fits(rows, size_key, time_key):
    rows = [r for r in rows if r.get(time_key)]
    s = [r[size_key] for r in rows]
    t = [r[time_key] for r in rows]
    full = fit_power_law(s, t)
    upper = fit_power_law(s[len(s) // 2:], t[len(s) // 2:]) if len(s) >= 4 else None
    return {"exponent": full and full["exponent"], "prefactor": full and full["prefactor"],
            "exponent_upper_half": upper and upper["exponent"], "points": len(s),
            "size_range": [min(s), max(s)] if s else None}


def expected_agents(radius):
    return PAPER_AGENTS * (PAPER_RADIUS / radius) ** 3


def agent_radii(quick, max_agents):
    radii = list(QUICK_RADII if quick else AGENT_RADII)
    if max_agents:
        radii = [r for r in radii if expected_agents(r) <= 1.05 * max_agents]
        if not radii or expected_agents(radii[-1]) < 0.8 * max_agents:
            radii.append(PAPER_RADIUS * (PAPER_AGENTS / max_agents) ** (1 / 3))
    return radii


# ----------------------------------------------------------------------------- agents
def _bench_forces_and_fire(stages, tissue, field, big, m, row):
    """The forces and fire stages of one tissue: first call (neighbour list build
    included), then repeated force evaluations and short FIRE runs on one NeighbourList."""
    import ab_models as ab

    out = np.empty_like(tissue.positions)
    def first_call():  # the neighbour list's build, then the forces
        nl = ab.NeighbourList(tissue)
        ab.tissue_forces(tissue, field, out=out, nlist=nl)
        return nl
    t_first, nl = best_of(first_call, 1)
    entries = int(nl.n_entries)
    t_f, _ = best_of(lambda: ab.tissue_forces(tissue, field, out=out, nlist=nl), 3 if big else 7)
    if "forces" in stages:
        row("forces", m, t_f, 3 if big else 7, neighbour_entries=entries,
            entries_per_s=entries / t_f, first_call_incl_neighbour_list_s=t_first)
    if "fire" in stages:
        its = []
        for _ in range(2 if big else 3):
            rp = ab.equilibrate(tissue, field, tol=1e-12, max_iterations=FIRE_ITERATIONS, nlist=nl)
            its.append((rp.wall_s / max(rp.iterations, 1), rp.iterations, rp.neighbour_rebuilds))
        t_it, n_it, rebuilds = min(its)
        row("fire", m, t_it, len(its), iterations_per_call=n_it,
            neighbour_rebuilds_in_best_call=rebuilds, entries_per_s=entries / t_it)


def bench_agents(stages, radii, log=print):
    import ab_models as ab
    import coupling
    from coupling.meshes import paper_tube_mesh

    from .bench_ab import L, RO, tube_inside

    nodes, cells = paper_tube_mesh()
    field = ab.ForceField(BOND_COEFFICIENTS)
    rng = np.random.default_rng(0)
    U = rng.normal(scale=0.01, size=(nodes.shape[0], 3))
    lo, hi = [0.0, -RO, -RO], [L, RO, RO]

    # warm-up: load or compile every Numba kernel on a small vessel
    t0 = time.perf_counter()
    r0 = 0.2
    p = ab.seed_poisson_disc(tube_inside, lo, hi, ab.default_min_distance(r0), seed=1)
    t = ab.make_tissue(p, r0, cutoff=BOND_CUTOFF)
    ab.tissue_forces(t, field)
    ab.equilibrate(t, field, tol=1e-12, max_iterations=3)
    coupling.locate(nodes, cells, t.reference)
    coupling.build_interpolation(nodes, cells, t.reference, snap_tolerance=PAPER_RADIUS).apply(U)
    warmup_s = time.perf_counter() - t0
    del p, t
    mesh_setup_s, locator = best_of(lambda: coupling.CellLocator(nodes, cells), 3)

    rows = {s: [] for s in stages}
    for radius in radii:
        d = ab.default_min_distance(radius)
        big = expected_agents(radius) > 5e5
        rep = 3         # the same at every size: a single shot at the large end would bias p up

        def row(stage, size, s, repeat, **extra):
            r = {"agent_radius_mm": radius, "agents": int(size), "time_s": s,
                 "rate_per_s": size / s, "repeat": repeat, "loadavg": list(os.getloadavg()),
                 **extra}
            rows[stage].append(r)
            log(f"  {stage:13s} r={radius:.4f} M={size:8d} {s:9.4f} s  {size / s:12.4g} /s  "
                f"load {r['loadavg'][0]:.2f}")
            return r

        t_seed, pts = best_of(lambda: ab.seed_poisson_disc(tube_inside, lo, hi, d, seed=0), rep)
        m = len(pts)
        if "seeding" in stages:
            row("seeding", m, t_seed, rep, min_distance_mm=d)
        need_tissue = any(s in stages for s in ("bonds", "forces", "fire", "locate", "interpolation"))
        if not need_tissue:
            continue
        t_bond, tissue = best_of(lambda: ab.make_tissue(pts, radius, cutoff=BOND_CUTOFF), rep)
        del pts
        if "bonds" in stages:
            row("bonds", m, t_bond, rep, bonds=int(tissue.n_bonds), cutoff=BOND_CUTOFF)
        if "forces" in stages or "fire" in stages:
            _bench_forces_and_fire(stages, tissue, field, big, m, row)
        ref = np.ascontiguousarray(tissue.reference)
        n_bonds = int(tissue.n_bonds)
        del tissue
        if "locate" in stages:
            # the agent-dependent cost: a CellLocator of the mesh built once (as the
            # pipeline does), then locate(points); coupling.locate (mesh set-up included,
            # a constant ~0.1 s that would flatter the exponent) and build_interpolation
            # (locate + W) are reported beside
            t_loc, (cell, _) = best_of(lambda: locator.locate(ref), rep)
            t_one, _ = best_of(lambda: coupling.locate(nodes, cells, ref), rep)
            t_build, interp = best_of(lambda: coupling.build_interpolation(
                nodes, cells, ref, snap_tolerance=PAPER_RADIUS, locator=locator), rep)
            row("locate", m, t_loc, rep, outside_before_snap=int((cell < 0).sum()),
                coupling_locate_incl_mesh_setup_s=t_one, locate_and_build_W_s=t_build,
                mesh_setup_s=mesh_setup_s, mesh_cells=int(cells.shape[0]))
        if "interpolation" in stages:
            if "locate" not in stages:
                interp = coupling.build_interpolation(nodes, cells, ref, snap_tolerance=PAPER_RADIUS,
                                                      locator=locator)
            buf = np.empty((m, 3))
            t_app, _ = best_of(lambda: interp.apply(U, out=buf), 10)
            row("interpolation", m, t_app, 10, fe_nodes=int(nodes.shape[0]))
            del buf
        interp = None
        del ref, n_bonds
    return rows, warmup_s


# ----------------------------------------------------------------------------- FE
def fe_sizes(quick, max_dofs):
    from .bench_fe import SIZES
    sizes = list(FE_QUICK_SIZES if quick else SIZES)
    if max_dofs:
        sizes = [s for s in sizes if 3 * (s[0] + 1) * s[1] * (s[2] + 1) <= max_dofs] or sizes[:1]
    return sizes


def fe_row(r, load):
    keep = ("mesh", "dofs", "linear_solver", "newton_iterations", "cutbacks", "krylov_iterations",
            "factorizations", "assembly_s_per_iteration", "solve_reusing_s_per_iteration",
            "krylov_its_per_reusing_solve", "factorization_s", "pressurisation_solve_s",
            "process_wall_s", "run_wall_s", "cpu_s_per_rank", "peak_rss_gib_per_rank",
            "inner_radius_mm", "petsc_options")
    out = {k: r.get(k) for k in keep}
    out.update(time_s=r["s_per_newton_iteration"], rate_per_s=r["dofs"] / r["s_per_newton_iteration"],
               loadavg=[r["load_average"][0], *load[1:]], loadavg_after=r["load_average"][1])
    # the case is one single-threaded process: CPU time / wall time of the run is the share
    # of a core it got; time_s x that share estimates the time on an idle core (an estimate:
    # it assumes the contention was uniform over the run)
    frac = min(1.0, r["cpu_s_per_rank"][0] / r["run_wall_s"]) if r.get("run_wall_s") else None
    out.update(cpu_fraction=frac, time_s_load_corrected=frac and out["time_s"] * frac)
    return out


def bench_fe(sizes, linear="auto", petsc=None, first_step=False, timeout=None, log=print,
             name="fe_newton"):
    from .bench_fe import run_case
    rows, failures = [], []
    kw = {"load_steps": 1, "pressure_kpa": FIRST_STEP_KPA} if first_step else {}
    for size in sizes:
        load = os.getloadavg()
        try:
            r = run_case(size, 1, "fixed", linear, petsc=petsc, timeout=timeout, **kw)
        except subprocess.TimeoutExpired:
            failures.append({"mesh": "x".join(map(str, size)), "error": f"timeout after {timeout} s"})
            log(f"  {name:13s} {size} timeout after {timeout} s; larger sizes skipped")
            break
        except RuntimeError as exc:
            failures.append({"mesh": "x".join(map(str, size)), "error": str(exc)[-500:]})
            log(f"  {name:13s} {size} failed; larger sizes skipped")
            break
        rows.append(fe_row(r, load))
        x = rows[-1]
        log(f"  {name:13s} dofs={x['dofs']:7d} {x['time_s']:8.4f} s/it ({x['newton_iterations']} its, "
            f"{x['krylov_iterations']} krylov, "
            f"{x['factorizations']} setups, asm "
            f"{x['assembly_s_per_iteration']:.3f})  load {load[0]:.2f}")
    return rows, failures


# ----------------------------------------------------------------------------- report
def summarise(res):
    summ = []
    for stage, st in res["stages"].items():
        f = st.get("fit")
        if not f or f.get("exponent") is None:
            continue
        kind = "fe" if stage.startswith("fe_newton") else "agents"
        rows = st["rows"]
        summ.append({"stage": stage, "size": "dofs" if kind == "fe" else "agents",
                     "sizes": f["size_range"], "points": f["points"], "exponent": f["exponent"],
                     "exponent_upper_half": f["exponent_upper_half"], "target": TARGET[kind],
                     "met": f["exponent"] <= TARGET[kind],
                     "time_at_largest_s": rows[-1]["time_s"]})
    return summ


def markdown(res, study=None):
    L = ["# Benchmarks: cost of each stage against problem size", "",
         f"`{res['command']}` — commit `{(res['git']['commit'] or '?')[:10]}`"
         f"{' (dirty tree)' if res['git']['dirty'] else ''}, {res['machine']['nproc']} cores, "
         f"{res['machine']['numba_threads']} Numba threads, load average at start "
         f"{res['machine']['loadavg_at_start'][0]:.2f}; whole run {res['wall_s']:.0f} s. "
         "The machine is shared with other engineers' jobs: timings are pessimistic; every row "
         "of benchmarks.json carries its load average.", "",
         "Exponent p: least squares of log time on log size over the whole ladder (upper half "
         "beside it). Target: p <= 1.15 for agent stages, <= 1.3 for the FE Newton iteration. "
         "FE 'load-corrected': each single-threaded FE case's time x its CPU time / wall time "
         "(an estimate of the idle-core time, assuming uniform contention). At the small end "
         "of the agent ladder a Numba parallel region (forces, FIRE, apply W) takes a few ms "
         "whenever the other core is busy (thread wake-up) against 0.1-1 ms otherwise; those "
         "points flatten the fit, so an exponent below 1 is not a claim of sub-linear cost "
         "(the upper-half value and the rate at the largest size are the better guides).", "",
         "| stage | size | range | points | exponent p | p (upper half) | target | met? | time at largest |",
         "|---|---|---|---|---|---|---|---|---|"]
    for s in res["summary"]:
        up = s["exponent_upper_half"]
        L.append(f"| {s['stage']} | {s['size']} | {s['sizes'][0]:,}–{s['sizes'][1]:,} | {s['points']} | "
                 f"{s['exponent']:.2f} | {'' if up is None else f'{up:.2f}'} | <= {s['target']} | "
                 f"{'yes' if s['met'] else '**no**'} | {s['time_at_largest_s']:.4g} s |")
    for name, fe in res["stages"].items():
        if not name.startswith("fe_newton") or not fe.get("parts_fit") or not fe.get("rows"):
            continue
        L += ["", f"FE Newton iteration ({name}), parts (solver "
              f"`{fe['rows'][-1]['linear_solver']}`): " + ", ".join(
                  f"{k} p = {v['exponent']:.2f}" for k, v in fe["parts_fit"].items()
                  if v and v.get("exponent") is not None)]
    if study:
        L += ["", "## FE linear solver study (first load step only)", "",
              f"From `{study.get('command', '')}` ({study.get('file', '')}). Each variant on the FE "
              "ladder, first load step of the ramp (13.332/5 kPa, one step, fixed ends, "
              "κ/μ = 1000); s/it = solve time / Newton iterations incl. the preconditioner "
              "set-ups. Tunings are benchmark-only PETSc options; the solver code is unchanged. "
              "MUMPS reports the ordering it used (INFOG(7), in each row's petsc_options where "
              "recorded): the automatic choice is PORD above ~9k dofs (AMF below), and a METIS "
              "request (ICNTL(7)=5) also runs PORD, i.e. this MUMPS build has no METIS.", "",
              "| variant | solver.linear | PETSc options | dofs range | exponent p | p (upper half) "
              "| p (load-corrected) | s/it at 64k dofs | s/it at largest | <= 1.3? | notes |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, v in study["variants"].items():
            rows, f = v["rows"], v["fit"]
            at64 = next((r["time_s"] for r in rows if r["dofs"] == 63936), None)
            note = "; ".join(x["mesh"] + ": " + x["error"].splitlines()[-1][:80] for x in v["failures"])
            if rows:
                inner = rows[-1].get("inner_krylov_iterations")
                note = (f"{rows[-1]['newton_iterations']} Newton its, {rows[-1]['krylov_iterations']} "
                        f"Krylov its" + (f" ({inner} inner)" if inner else "") +
                        f" at {rows[-1]['dofs']:,} dofs" + ("; " + note if note else ""))
            p = f.get("exponent") if f else None
            up = f.get("exponent_upper_half") if f else None
            lc = (v.get("fit_load_corrected") or {}).get("exponent")
            opts = ", ".join(f"{k}={val}" for k, val in v["petsc"].items()) or "—"
            L.append(f"| {name} | {v['linear']} | {opts} | "
                     f"{(f['size_range'][0] if f and f['size_range'] else 0):,}–"
                     f"{(f['size_range'][1] if f and f['size_range'] else 0):,} | "
                     f"{'' if p is None else f'{p:.2f}'} | {'' if up is None else f'{up:.2f}'} | "
                     f"{'' if lc is None else f'{lc:.2f}'} | "
                     f"{'' if at64 is None else f'{at64:.3f}'} | "
                     f"{(rows[-1]['time_s'] if rows else float('nan')):.3f} | "
                     f"{'' if p is None else ('yes' if p <= 1.3 else 'no')} | {note} |")
    return "\n".join(L) + "\n"


def plot(res, path, study=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agent = [s for s in AGENT_STAGES if res["stages"].get(s, {}).get("rows")]
    fe = res["stages"].get("fe_newton", {})
    n = bool(agent) + bool(fe.get("rows"))
    if n == 0:
        return
    fig, axes = plt.subplots(1, n, figsize=(6.5 * n + 2.5 * bool(fe.get("rows")), 4.8), squeeze=False)
    axes = list(axes[0])
    if agent:
        ax = axes.pop(0)
        for s in agent:
            st = res["stages"][s]
            x = [r["agents"] for r in st["rows"]]
            y = [r["time_s"] for r in st["rows"]]
            p = st["fit"]["exponent"]
            ax.loglog(x, y, "o-", label=f"{s} (p = {p:.2f})" if p is not None else s)
        ax.set_xlabel("agents")
        ax.set_ylabel("seconds per call")
        ax.set_title(f"agent stages (target p <= {TARGET['agents']})", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    if fe.get("rows"):
        ax = axes.pop(0)
        x = [r["dofs"] for r in fe["rows"]]
        p = fe["fit"]["exponent"]
        ax.loglog(x, [r["time_s"] for r in fe["rows"]], "o-", lw=2,
                  label=f"Newton iteration, {fe['rows'][-1]['linear_solver']}, full ramp (p = {p:.2f})")
        for key, lab in (("assembly_s_per_iteration", "assembly"),
                         ("solve_reusing_s_per_iteration", "solve reusing setup"),
                         ("factorization_s", "one factorisation")):
            pts = [(r["dofs"], r[key]) for r in fe["rows"] if r.get(key)]
            if pts:
                pf = fe["parts_fit"].get(key) or {}
                ax.loglog(*zip(*pts), "s:", ms=4,
                          label=f"  {lab} (p = {pf.get('exponent', float('nan')):.2f})")
        for name, st in res["stages"].items():
            if name.startswith("fe_newton_") and st.get("rows") and st["fit"].get("exponent") is not None:
                ax.loglog([r["dofs"] for r in st["rows"]], [r["time_s"] for r in st["rows"]], "o-", lw=2,
                          label=f"Newton iteration, {st['linear']}, full ramp (p = {st['fit']['exponent']:.2f})")
        if study:
            for name, v in study["variants"].items():
                if v["rows"] and v["fit"] and v["fit"].get("exponent") is not None:
                    ax.loglog([r["dofs"] for r in v["rows"]], [r["time_s"] for r in v["rows"]], "^--",
                              ms=4, lw=0.8, label=f"{name}, 1st step (p = {v['fit']['exponent']:.2f})")
        ax.set_xlabel("dofs")
        ax.set_ylabel("seconds")
        ax.set_title(f"FE Newton iteration, κ/μ = 1000 (target p <= {TARGET['fe']})", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    g = res["git"]
    fig.suptitle(f"commit {(g['commit'] or '?')[:10]}{' dirty' if g['dirty'] else ''}, "
                 f"{res['machine']['nproc']} shared cores, load at start "
                 f"{res['machine']['loadavg_at_start'][0]:.2f} (timings pessimistic)", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


# ----------------------------------------------------------------------------- main
def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small ladder (smoke test)")
    ap.add_argument("--out", default="results/benchmarks.json",
                    help="JSON path; the .png and .md are written beside it")
    ap.add_argument("--stages", default=",".join(STAGES), help=f"comma list of {', '.join(STAGES)} (none: only the solver study)")
    ap.add_argument("--max-agents", type=int, default=None)
    ap.add_argument("--max-dofs", type=int, default=None)
    ap.add_argument("--fe-solvers", default="",
                    help=f"solver study, comma list of {', '.join(FE_VARIANTS)}; "
                         "name@N limits that variant to N dofs")
    ap.add_argument("--fe-linear", default="auto",
                    help="solver.linear of the fe_newton stage (auto, lagged_lu, gmg, ...); a comma "
                         "list adds a stage fe_newton_NAME for each further solver")
    ap.add_argument("--fe-timeout", type=float, default=400.0,
                    help="seconds per FE case of the solver study; larger sizes are skipped after")
    ap.add_argument("--study", default=None,
                    help="solver-study JSON file(s) (from --fe-solvers), comma separated, to include "
                         "in the .md/.png")
    ap.add_argument("--report-only", action="store_true",
                    help="measure nothing: rewrite the .md/.png from the JSON at --out (and --study)")
    a = ap.parse_args(argv)
    a.stages = [s.strip() for s in a.stages.split(",") if s.strip() and s.strip() != "none"]
    bad = [s for s in a.stages if s not in STAGES]
    variants = [s.strip() for s in a.fe_solvers.split(",") if s.strip()]
    variants = [(v.split("@")[0], int(v.split("@")[1]) if "@" in v else None) for v in variants]
    bad += [v for v, _ in variants if v not in FE_VARIANTS]
    a.fe_linear = [s.strip() for s in a.fe_linear.split(",") if s.strip()] or ["auto"]
    bad += [f"--fe-linear {v}" for v in a.fe_linear
            if v not in {lin for lin, _ in FE_VARIANTS.values()} | {"auto"}]
    if bad:
        ap.error(f"unknown stage or solver variant: {', '.join(bad)}")
    a.fe_solvers = variants
    return a


def load_studies(paths, own=None):
    """Merge the solver studies of several JSON files (later runs of a variant get a suffix)."""
    merged = {"command": [], "file": [], "variants": {}}
    items = ([(own, "this run")] if own else []) + \
        [(json.loads(Path(f).read_text()).get("fe_solver_study"), f) for f in paths]
    for k, (st, f) in enumerate(items):
        if not st:
            continue
        merged["command"].append(st.get("command", ""))
        merged["file"].append(str(f))
        for name, v in st["variants"].items():
            key, n = name, 1
            while key in merged["variants"]:
                n += 1
                key = f"{name} (run {n})"
            merged["variants"][key] = v
    if not merged["variants"]:
        return None
    merged["command"] = "; ".join(merged["command"])
    merged["file"] = ", ".join(merged["file"])
    return merged


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    a = parse_args(argv)
    t0 = time.perf_counter()
    out = Path(a.out)
    studies = [f for f in (a.study or "").split(",") if f and Path(f).exists()]
    if a.report_only:
        res = json.loads(out.read_text())
        study = load_studies(studies, res.get("fe_solver_study"))
        write_text(out.with_suffix(".md"), markdown(res, study))
        plot(res, out.with_suffix(".png"), study)
        print(f"rewrote {out.with_suffix('.md')}, {out.with_suffix('.png')}")
        return 0
    res = {"benchmark": "multiscale.experiments.benchmarks",
           "command": "python -m multiscale.experiments.benchmarks " + " ".join(argv),
           "git": git_info(), "machine": machine_info(), "quick": a.quick,
           "targets": {"agent_stages_exponent_max": TARGET["agents"], "fe_dofs_exponent_max": TARGET["fe"]},
           "stages": {}}
    agent_stages = [s for s in a.stages if s in AGENT_STAGES]
    if agent_stages:
        radii = agent_radii(a.quick, a.max_agents)
        print(f"agent stages {agent_stages} at radii {[round(r, 4) for r in radii]} mm", flush=True)
        rows, warm = bench_agents(agent_stages, radii)
        res["numba_warmup_s"] = warm
        for s in agent_stages:
            res["stages"][s] = {"size": "agents", "rows": rows[s], "fit": fits(rows[s], "agents", "time_s")}
        if "locate" in agent_stages:
            res["stages"]["locate"]["extra_fits"] = {
                k: fits(rows["locate"], "agents", k)
                for k in ("coupling_locate_incl_mesh_setup_s", "locate_and_build_W_s")}
        if "forces" in agent_stages:
            res["stages"]["forces"]["extra_fits"] = {
                "first_call_incl_neighbour_list_s": fits(rows["forces"], "agents",
                                                         "first_call_incl_neighbour_list_s")}
    sizes = fe_sizes(a.quick, a.max_dofs)
    if "fe_newton" in a.stages:
        print(f"fe_newton on meshes {sizes}", flush=True)
        if not a.quick:                                 # fill the FFCx JIT cache (the timed
            bench_fe(sizes[:1], log=lambda *_: None)   # solve excludes form compilation anyway)
        for k, linear in enumerate(a.fe_linear):
            stage = "fe_newton" if k == 0 else f"fe_newton_{linear}"
            rows, failures = bench_fe(sizes, linear, name=stage)
            parts = {p: fits(rows, "dofs", p) for p in ("assembly_s_per_iteration",
                                                        "solve_reusing_s_per_iteration", "factorization_s",
                                                        "time_s_load_corrected")}
            res["stages"][stage] = {
                "size": "dofs", "measure": "full default pressurisation (5 load steps, fixed ends), "
                f"solve time / Newton iterations, solver.linear {linear}", "linear": linear,
                "rows": rows, "failures": failures,
                "fit": fits(rows, "dofs", "time_s"), "parts_fit": parts}
    study = None
    if a.fe_solvers:
        study = {"command": res["command"], "measure": "first load step only (13.332/5 kPa, one step)",
                 "variants": {}}
        for name, cap in a.fe_solvers:
            linear, petsc = FE_VARIANTS[name]
            vs = fe_sizes(a.quick, min(cap or a.max_dofs or 10 ** 9, a.max_dofs or 10 ** 9))
            print(f"solver study: {name} on {vs}", flush=True)
            rows, failures = bench_fe(vs, linear, petsc, first_step=True, timeout=a.fe_timeout,
                                      name=name)
            study["variants"][name] = {"linear": linear, "petsc": petsc, "max_dofs": cap,
                                       "fit_load_corrected": fits(rows, "dofs", "time_s_load_corrected"),
                                       "rows": rows,
                                       "failures": failures, "fit": fits(rows, "dofs", "time_s")}
        res["fe_solver_study"] = study
    study = load_studies(studies, study)
    res["summary"] = summarise(res)
    res["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    res["wall_s"] = time.perf_counter() - t0
    res["loadavg_at_end"] = list(os.getloadavg())
    write_json(out, res)
    write_text(out.with_suffix(".md"), markdown(res, study))
    plot(res, out.with_suffix(".png"), study)
    for s in res["summary"]:
        print(f"{s['stage']:13s} p = {s['exponent']:.2f} (upper half "
              f"{s['exponent_upper_half'] if s['exponent_upper_half'] is None else round(s['exponent_upper_half'], 2)}"
              f") target <= {s['target']}: {'met' if s['met'] else 'NOT met'}")
    print(f"wrote {out}, {out.with_suffix('.md')}, {out.with_suffix('.png')} in {res['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
