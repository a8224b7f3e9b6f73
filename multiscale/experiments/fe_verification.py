"""Verification of the FE model against the semi-analytic thick-walled tube.

    python -m multiscale.experiments.fe_verification [--out results] [--quick]
    mpirun -n 2 python -m multiscale.experiments.fe_verification      (same tables)

Writes ``fe_verification.json``, ``fe_verification.md`` and ``fe_verification.png``:

1. FE inner/outer radius against ``fe_models.tube_inflation_exact`` for both end
   conditions, a neo-Hookean (the paper calibration) and a six-term polynomial, at three
   mesh refinements (the finest is the default mesh 8 x 64 x 36).
2. No locking: bulk/shear ratio 10^2, 10^3, 10^4 at the default mesh against the
   incompressible solution, beside the same runs with the volumetric term fully
   integrated (2x2x2), which locks.
3. The paper scene (default scene, 13.332 kPa): radii with fixed and free ends.

Free ends: the mean radius of all lumen nodes (the FE history's definition) includes
the end regions, where the traction-free end faces differ from the exact solution's
St-Venant stress distribution; the mid-section radius (nodes at x = L/2) is reported too.
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import numpy as np
from mpi4py import MPI

from fe_models import run_pressurization, tube_inflation_exact
from fe_models.history import read_history
from fe_models.material import load_calibration
from multiscale.atomic import save_figure, write_json_and_markdown
from multiscale.fe_settings import fe_settings
from multiscale.scene import load_scene

SIX_TERM = [0.01, 0.05, 0.3, 1.0, 3.0, 6.0]   # stiffening: W' grows to ~7.5 C10
MESHES = [(2, 16, 9), (4, 32, 18), (8, 64, 36)]
QUICK_MESHES = [(1, 8, 4), (2, 16, 9), (4, 32, 18)]
RATIOS = [1e2, 1e3, 1e4]
PRESSURE_KPA = 13.332
RI, RO, L = 1.26, 2.32, 4.5


def case_settings(mesh, ends, ratio=1000.0, coefficients=None):
    """FE settings of one case: the default scene's tube (any n_axial, also odd ones) with
    the paper calibration or the given C_i0 (MPa), history only."""
    nr, nt, nx = mesh
    settings = fe_settings(load_scene(None, ["output.items=['fe_history']"]))
    material = {"bulk_shear_ratio": ratio}
    if coefficients is None:
        material.update(calibration="media_paper", coefficients_mpa=())
    else:
        material.update(coefficients_mpa=tuple(coefficients))
    return settings.replace(
        geometry={"length_mm": L, "inner_radius_mm": RI, "outer_radius_mm": RO, "sector": "full"},
        mesh={"n_radial": nr, "n_circumferential": nt, "n_axial": nx, "file": ""},
        material=material,
        loading={"pressure_kpa": PRESSURE_KPA, "load_steps": 5, "ends": ends, "max_cutbacks": 6},
        solver={"linear": "auto"})


def run_case(settings, comm, workdir, solver_overrides=None):
    out = pathlib.Path(workdir) / f"case{time.perf_counter_ns()}"
    out = pathlib.Path(comm.bcast(str(out), root=0))
    res = run_pressurization(settings, out, comm=comm, progress=False,
                             solver_overrides=solver_overrides)
    mid = None
    if comm.rank == 0:
        h = read_history(out / "fe_history.h5")
        X, U = h["mesh/nodes"], h["steps/displacement"][-1]
        r0 = np.hypot(X[:, 1], X[:, 2])
        ring = np.abs(X[:, 0] - L / 2) < 1e-9
        if ring.any():
            x = X + U
            r = np.hypot(x[:, 1], x[:, 2])
            mid = (float(r[ring & (np.abs(r0 - RI) < 1e-9)].mean()),
                   float(r[ring & (np.abs(r0 - RO) < 1e-9)].mean()))
    mid = comm.bcast(mid, root=0)
    fe = res["fe"]
    return {"inner": fe["inner_radius_mm"], "outer": fe["outer_radius_mm"],
            "axial_stretch": fe["axial_stretch"], "mid_inner": mid[0] if mid else None,
            "mid_outer": mid[1] if mid else None, "dofs": fe["dofs"], "cells": fe["cells"],
            "newton_iterations": fe["newton_iterations"], "cutbacks": fe["cutbacks"],
            "solve_s": fe["solve_s"], "coefficients": res["material"]["C_i0"]}


def pct(a, b):
    return 100.0 * (a / b - 1.0) if a is not None else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results", help="directory for the tables (results)")
    ap.add_argument("--quick", action="store_true", help="coarser meshes (smoke test)")
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    out = pathlib.Path(args.out)
    meshes = QUICK_MESHES if args.quick else MESHES
    default_mesh = meshes[-1]
    P = PRESSURE_KPA * 1e-3
    paper_c = load_calibration("media_paper")["coefficients_mpa"]
    materials = {"neo-Hookean (media_paper)": None, "six-term polynomial": SIX_TERM}
    t_start = time.perf_counter()
    rows, locking, paper = [], [], {}

    def say(msg):
        if comm.rank == 0:
            print(msg, flush=True)

    with tempfile.TemporaryDirectory(prefix="fe_verification_") as tmp:
        tmp = comm.bcast(tmp, root=0)
        for name, coeffs in materials.items():
            c = paper_c if coeffs is None else coeffs
            for ends in ("fixed", "free"):
                ri, ro, lz = tube_inflation_exact(c, RI, RO, P, ends)
                for mesh in meshes:
                    r = run_case(case_settings(mesh, ends, 1000.0, coeffs), comm, tmp)
                    row = dict(material=name, ends=ends, mesh="x".join(map(str, mesh)),
                               exact_inner=ri, exact_outer=ro, exact_axial_stretch=lz, **r)
                    row["err_inner_pct"] = pct(r["inner"], ri)
                    row["err_outer_pct"] = pct(r["outer"], ro)
                    row["err_mid_inner_pct"] = pct(r["mid_inner"], ri)
                    row["err_axial_stretch_pct"] = pct(r["axial_stretch"], lz)
                    rows.append(row)
                    say(f"{name:28s} {ends:5s} {row['mesh']:8s} inner {r['inner']:.5f} "
                        f"({row['err_inner_pct']:+.3f} %) outer {r['outer']:.5f} "
                        f"({row['err_outer_pct']:+.3f} %)  {r['solve_s']:.1f} s")
                    if coeffs is None and mesh == default_mesh:
                        paper[ends] = dict(row)
        for ends in ("fixed", "free"):
            ri, ro, _ = tube_inflation_exact(paper_c, RI, RO, P, ends)
            for ratio in RATIOS:
                for label, over in (("one-point volumetric (default)", None),
                                    ("full 2x2x2 volumetric", {"volumetric_quadrature_degree": 2})):
                    if ends == "free" and over is not None:
                        continue
                    reuse = [r for r in rows if over is None and ratio == 1e3 and r["ends"] == ends
                             and r["coefficients"] == paper_c
                             and r["mesh"] == "x".join(map(str, default_mesh))]
                    r = dict(reuse[0]) if reuse else run_case(
                        case_settings(default_mesh, ends, ratio), comm, tmp, over)
                    row = {"ends": ends, "bulk_shear_ratio": ratio, "integration": label,
                           "mesh": "x".join(map(str, default_mesh)), "inner": r["inner"],
                           "outer": r["outer"], "exact_inner": ri, "exact_outer": ro,
                           "err_inner_pct": pct(r["inner"], ri),
                           "err_outer_pct": pct(r["outer"], ro),
                           "newton_iterations": r["newton_iterations"]}
                    locking.append(row)
                    say(f"locking {ends:5s} {ratio:8.0f} {label:32s} inner {r['inner']:.5f} "
                        f"({row['err_inner_pct']:+.3f} %)")
    result = {"pressure_kpa": PRESSURE_KPA, "reference": {"inner_radius_mm": RI,
              "outer_radius_mm": RO, "length_mm": L}, "ranks": comm.size,
              "six_term_coefficients_mpa": SIX_TERM, "paper_coefficients_mpa": paper_c,
              "verification": rows, "locking": locking, "paper_scene": paper,
              "wall_s": time.perf_counter() - t_start, "quick": args.quick}
    if comm.rank == 0:
        write_json_and_markdown(out, "fe_verification", result, markdown(result))
        plot(result, out / "fe_verification.png")
        print(f"wrote {out}/fe_verification.{{json,md,png}} in {result['wall_s']:.0f} s")
    return 0



def markdown(res):
    f = lambda v, d=4: "—" if v is None else f"{v:.{d}f}"
    lines = [f"# FE verification against the semi-analytic tube ({res['pressure_kpa']} kPa)", "",
             f"Reference tube: Ri {RI} mm, Ro {RO} mm, L {L} mm; kappa/mu = 1000 unless "
             f"stated; {res['ranks']} MPI rank(s). Command: "
             "`python -m multiscale.experiments.fe_verification`.", "",
             "## FE against exact (mean radius of all lumen / outer nodes; mid = at x = L/2)",
             "",
             "| material | ends | mesh nr×nθ×nx | dofs | FE inner | exact inner | err % | "
             "mid err % | FE outer | exact outer | err % | λz FE | λz exact |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["verification"]:
        lines.append(f"| {r['material']} | {r['ends']} | {r['mesh']} | {r['dofs']} | "
                     f"{f(r['inner'])} | {f(r['exact_inner'])} | {f(r['err_inner_pct'], 3)} | "
                     f"{f(r['err_mid_inner_pct'], 3)} | {f(r['outer'])} | {f(r['exact_outer'])} | "
                     f"{f(r['err_outer_pct'], 3)} | {f(r['axial_stretch'])} | "
                     f"{f(r['exact_axial_stretch'])} |")
    lines += ["", "## No locking: bulk/shear ratio at the default mesh (neo-Hookean, paper "
              "C10), against the incompressible solution", "",
              "| ends | κ/μ | volumetric integration | FE inner | exact inner | err % | "
              "FE outer | err % | Newton its |", "|---|---|---|---|---|---|---|---|---|"]
    for r in res["locking"]:
        lines.append(f"| {r['ends']} | {r['bulk_shear_ratio']:.0e} | {r['integration']} | "
                     f"{f(r['inner'])} | {f(r['exact_inner'])} | {f(r['err_inner_pct'], 3)} | "
                     f"{f(r['outer'])} | {f(r['err_outer_pct'], 3)} | "
                     f"{r['newton_iterations']} |")
    lines += ["", "## Paper scene (default scene: media_paper calibration, 8×64×36, "
              "13.332 kPa)", "", "| ends | inner mm | outer mm | paper FE (inner / outer) |",
              "|---|---|---|---|"]
    for ends, r in res["paper_scene"].items():
        ref = ("1.47 / 2.43" if ends == "fixed"
               else "— (the paper gives one pair; read as fixed ends)")
        lines.append(f"| {ends} | {f(r['inner'])} | {f(r['outer'])} | {ref} |")
    return "\n".join(lines) + "\n"


def plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for (mat, ends), style in zip([(m, e) for m in ("neo-Hookean (media_paper)",
                                                   "six-term polynomial")
                                   for e in ("fixed", "free")], ["o-", "s--", "^-", "v--"]):
        rr = [r for r in res["verification"] if r["material"] == mat and r["ends"] == ends]
        h = [1.0 / int(r["mesh"].split("x")[0]) for r in rr]
        axes[0].loglog(h, [abs(r["err_inner_pct"]) for r in rr], style, label=f"{mat}, {ends}")
    axes[0].set_xlabel("h / wall thickness (1 / n_radial)")
    axes[0].set_ylabel("|inner radius error| (%)")
    axes[0].legend(fontsize=7)
    axes[0].grid(True, which="both", alpha=0.3)
    for label, marker in (("one-point volumetric (default)", "o-"),
                          ("full 2x2x2 volumetric", "x--")):
        rr = [r for r in res["locking"] if r["integration"] == label and r["ends"] == "fixed"]
        axes[1].semilogx([r["bulk_shear_ratio"] for r in rr],
                         [r["err_inner_pct"] for r in rr], marker, label=label)
    axes[1].axhline(0, color="k", lw=0.5)
    axes[1].set_xlabel("bulk / shear ratio κ/μ")
    axes[1].set_ylabel("inner radius error vs incompressible exact (%)")
    axes[1].legend(fontsize=7)
    axes[1].grid(True, alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
