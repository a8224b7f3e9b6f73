"""Benchmark of the FE pressurisation: seconds per Newton iteration against dofs.

    python -m multiscale.experiments.bench_fe [--out results] [--quick] [--ranks 1 2]

Every case is the default scene's full pressurisation (5 load steps to 13.332 kPa, the
paper calibration, kappa/mu = 1000) on a tube mesh scaled in all three directions, run in
a subprocess, serially and under ``mpirun -n 2``. Reported per case: Newton iterations,
seconds per Newton iteration (whole solve / iterations, the honest average including
factorisations), and its parts per iteration: residual assembly, Jacobian assembly,
linear solve reusing the factorisation, and the cost of one factorisation. Also the whole
default pressurisation (8 x 64 x 36, both end conditions) wall time, the load average of
the machine during each case and the process CPU time (the machine is shared, so wall
times are upper bounds). Writes ``fe_bench.json``, ``fe_bench.md`` and ``fe_bench.png``
(log-log, with fitted exponents).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from multiscale.atomic import save_figure, write_json_and_markdown
from multiscale.fe_settings import fe_settings
from multiscale.scene import load_scene

SIZES = [(3, 24, 14), (4, 32, 18), (6, 48, 27), (8, 64, 36), (10, 80, 45), (13, 104, 58)]
QUICK_SIZES = [(2, 16, 9), (3, 24, 14), (4, 32, 18)]
DEFAULT = (8, 64, 36)


def case_settings(size, ends="fixed", linear="auto", load_steps=5, pressure_kpa=None,
                  petsc=None):
    """FE settings of one case: the default scene on an nr x nt x nx tube (any n_axial,
    also odd ones), history only; ``petsc``: benchmark-only PETSc options of the solver."""
    nr, nt, nx = size
    settings = fe_settings(load_scene(None, ["output.items=['fe_history']"]))
    loading = {"ends": ends, "load_steps": load_steps}
    if pressure_kpa is not None:
        loading["pressure_kpa"] = float(pressure_kpa)
    return settings.replace(mesh={"n_radial": nr, "n_circumferential": nt, "n_axial": nx},
                            loading=loading,
                            solver={"linear": linear, "petsc_options": dict(petsc or {})})


def case_main(argv):
    """One case, run inside the subprocess (possibly under mpirun)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", nargs=3, type=int, required=True)
    ap.add_argument("--ends", default="fixed")
    ap.add_argument("--linear", default="auto")
    ap.add_argument("--json", required=True)
    ap.add_argument("--load-steps", type=int, default=5)
    ap.add_argument("--pressure-kpa", type=float, default=None)
    ap.add_argument("--petsc", default="{}", help="JSON {option: value} set under the KSP's prefix")
    a = ap.parse_args(argv)
    # MPI and dolfinx are imported in the case's process only: the parent starts mpirun
    from mpi4py import MPI

    from fe_models import run_pressurization

    comm = MPI.COMM_WORLD
    petsc = json.loads(a.petsc)
    settings = case_settings(a.case, a.ends, a.linear, a.load_steps, a.pressure_kpa, petsc)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = comm.bcast(tmp, root=0)
        cpu0, t0 = time.process_time(), time.perf_counter()
        res = run_pressurization(settings, pathlib.Path(tmp) / "out", comm=comm, progress=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    cpus = comm.gather(cpu, root=0)
    rss = comm.gather(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20, root=0)
    if comm.rank == 0:
        fe = res["fe"]
        fe["case_wall_s"] = wall
        fe["cpu_s_per_rank"] = cpus
        fe["peak_rss_gib_per_rank"] = rss
        fe["petsc_options"] = {"requested": petsc}
        pathlib.Path(a.json).write_text(json.dumps(fe))


def mpirun(n):
    exe = shutil.which("mpirun") or shutil.which("mpiexec")
    if exe is None:
        return None
    cmd = [exe]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-run-as-root")
    return cmd + ["--oversubscribe", "-n", str(n)]


def run_case(size, ranks, ends="fixed", linear="auto", load_steps=5, pressure_kpa=None,
             petsc=None, timeout=None):
    """One pressurisation in a subprocess; returns the row dict (see the module docstring).
    ``load_steps``/``pressure_kpa``: a shorter ramp (e.g. only the first load step);
    ``petsc``: {option: value} applied under the solver's KSP prefix (benchmark-only
    tuning); ``timeout`` (s): raises subprocess.TimeoutExpired."""
    with tempfile.TemporaryDirectory() as tmp:
        js = pathlib.Path(tmp) / "case.json"
        cmd = [sys.executable, "-m", "multiscale.experiments.bench_fe", "--_case",
               "--case", *map(str, size), "--ends", ends, "--linear", linear, "--json", str(js),
               "--load-steps", str(load_steps), "--petsc", json.dumps(petsc or {})]
        if pressure_kpa is not None:
            cmd += ["--pressure-kpa", repr(float(pressure_kpa))]
        if ranks > 1:
            pre = mpirun(ranks)
            if pre is None:
                return None
            cmd = pre + cmd
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()[0]
        if proc.returncode != 0:
            raise RuntimeError(f"case {size} x{ranks} failed:\n{proc.stderr[-3000:]}")
        fe = json.loads(js.read_text())
    t = fe["timings"]
    n = max(t["newton_iterations_logged"], 1)
    reuse_n = max(n - t["preconditioner_setups"], 1)
    return {
        "mesh": "x".join(map(str, size)), "ranks": ranks, "ends": ends,
        "dofs": fe["dofs"], "cells": fe["cells"], "linear_solver": fe["linear_solver"],
        "newton_iterations": fe["newton_iterations"], "cutbacks": fe["cutbacks"],
        "krylov_iterations": t["krylov_iterations"],
        "factorizations": t["preconditioner_setups"],
        "s_per_newton_iteration": fe["solve_s"] / max(fe["newton_iterations"], 1),
        "residual_s_per_iteration": t["residual_s"] / n,
        "jacobian_s_per_iteration": t["jacobian_s"] / n,
        "assembly_s_per_iteration": (t["residual_s"] + t["jacobian_s"]) / n,
        "solve_s_per_iteration": t["linear_solve_s"] / n,
        "solve_reusing_s_per_iteration": t["solve_reusing_s"] / reuse_n,
        "krylov_its_per_reusing_solve": t["krylov_iterations_reusing"] / reuse_n,
        "factorization_s": (t["solve_with_setup_s"] / t["preconditioner_setups"]
                            if t["preconditioner_setups"] else None),
        "pressurisation_solve_s": fe["solve_s"], "run_wall_s": fe["wall_s"],
        "process_wall_s": wall, "cpu_s_per_rank": fe["cpu_s_per_rank"],
        "peak_rss_gib_per_rank": fe["peak_rss_gib_per_rank"],
        "load_average": [load0, load1], "inner_radius_mm": fe["inner_radius_mm"],
        "outer_radius_mm": fe["outer_radius_mm"],
        "petsc_options": fe.get("petsc_options"),
    }


def fit_exponent(rows, key):
    rows = [r for r in rows if r.get(key)]
    if len(rows) < 2:
        return None
    x = np.log([r["dofs"] for r in rows])
    y = np.log([r[key] for r in rows])
    return float(np.polyfit(x, y, 1)[0])


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if "--_case" in argv:
        argv = [a for a in argv if a != "--_case"]
        return case_main(argv) or 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    sizes = QUICK_SIZES if args.quick else SIZES
    default = sizes[-1] if args.quick else DEFAULT
    t0 = time.perf_counter()
    run_case(sizes[0], 1)                      # warm the JIT cache
    scaling, default_runs = [], []
    for ranks in args.ranks:
        for size in sizes:
            r = run_case(size, ranks)
            if r is None:
                continue
            scaling.append(r)
            print(f"{r['mesh']:10s} x{ranks} dofs {r['dofs']:7d}  {r['s_per_newton_iteration']:.3f} "
                  f"s/it ({r['newton_iterations']} its, asm {r['assembly_s_per_iteration']:.3f}, "
                  f"solve {r['solve_reusing_s_per_iteration']:.3f}, factor "
                  f"{r['factorization_s'] or 0:.2f} x{r['factorizations']})  load "
                  f"{r['load_average'][0]:.1f}", flush=True)
            if size == default:
                default_runs.append(r)
        free = run_case(default, ranks, "free")
        if free is not None:
            default_runs.append(free)
            print(f"default free x{ranks}: {free['run_wall_s']:.1f} s, "
                  f"{free['s_per_newton_iteration']:.3f} s/it", flush=True)
    exps = {}
    for ranks in args.ranks:
        rr = [r for r in scaling if r["ranks"] == ranks]
        exps[str(ranks)] = {k: fit_exponent(rr, k) for k in (
            "s_per_newton_iteration", "assembly_s_per_iteration",
            "solve_reusing_s_per_iteration", "factorization_s")}
    result = {"scaling": scaling, "default_pressurisation": default_runs,
              "fitted_exponents": exps, "cpus": os.cpu_count(),
              "wall_s": time.perf_counter() - t0,
              "command": "python -m multiscale.experiments.bench_fe"}
    write_json_and_markdown(out, "fe_bench", result, markdown(result))
    plot(result, out / "fe_bench.png")
    print(f"wrote {out}/fe_bench.{{json,md,png}} in {result['wall_s']:.0f} s")
    return 0


def markdown(res):
    lines = ["# FE benchmark: seconds per Newton iteration", "",
             "Default scene pressurisation (5 load steps, fixed ends unless stated), "
             "lagged-LU Newton-GMRES. `s/it` = solve time / Newton iterations (includes "
             "the factorisations); parts per iteration: assembly (residual + Jacobian), "
             "a GMRES solve that reuses the factorisation, one factorisation. Load = "
             "1-min load average when the case started (2 cores; the machine is shared).",
             "", "| mesh | ranks | dofs | Newton its | s/it | assembly s/it | solve s (reuse) "
             "| GMRES its/solve | factorisation s × n | solve total s | run wall s | CPU s "
             "(rank 0) | peak RSS GiB/rank | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["scaling"] + [r for r in res["default_pressurisation"] if r["ends"] == "free"]:
        mesh = r["mesh"] + (" (free)" if r["ends"] == "free" else "")
        lines.append(
            f"| {mesh} | {r['ranks']} | {r['dofs']} | {r['newton_iterations']} | "
            f"{r['s_per_newton_iteration']:.3f} | {r['assembly_s_per_iteration']:.3f} | "
            f"{r['solve_reusing_s_per_iteration']:.3f} | {r['krylov_its_per_reusing_solve']:.1f} | "
            f"{(r['factorization_s'] or 0):.2f} × {r['factorizations']} | "
            f"{r['pressurisation_solve_s']:.1f} | {r['run_wall_s']:.1f} | "
            f"{r['cpu_s_per_rank'][0]:.1f} | {max(r['peak_rss_gib_per_rank']):.2f} | "
            f"{r['load_average'][0]:.1f} |")
    lines += ["", "Fitted exponents p (cost ∝ dofs^p):", ""]
    for ranks, e in res["fitted_exponents"].items():
        lines.append(f"* {ranks} rank(s): " + ", ".join(
            f"{k} {v:.2f}" for k, v in e.items() if v is not None))
    return "\n".join(lines) + "\n"


def plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for ranks, style in (("1", "-"), ("2", "--")):
        rr = [r for r in res["scaling"] if str(r["ranks"]) == ranks]
        if not rr:
            continue
        d = [r["dofs"] for r in rr]
        e = res["fitted_exponents"][ranks]
        ax.loglog(d, [r["s_per_newton_iteration"] for r in rr], "o" + style,
                  label=f"s per Newton iteration, {ranks} rank(s) (p={e['s_per_newton_iteration']:.2f})")
        ax.loglog(d, [r["assembly_s_per_iteration"] for r in rr], "s" + style,
                  label=f"assembly, {ranks} rank(s) (p={e['assembly_s_per_iteration']:.2f})")
        ax.loglog(d, [r["solve_reusing_s_per_iteration"] for r in rr], "^" + style,
                  label=f"GMRES solve reusing LU, {ranks} rank(s)")
    ax.axhline(1.5, color="r", lw=0.8)
    ax.axvline(64_000, color="r", lw=0.8, ls=":")
    ax.text(7e4, 1.65, "budget: 1.5 s per iteration at 64k dofs", color="r", fontsize=7)
    ax.set_xlabel("dofs")
    ax.set_ylabel("seconds")
    ax.set_title("FE pressurisation, lagged-LU Newton-GMRES (κ/μ = 1000)", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
