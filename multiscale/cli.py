"""The `multiscale` command.

    multiscale run [SCENE] --out DIR [--set section.key=value ...] [--overwrite]
                   [--allow-unconverged] [--force]
    multiscale run [SCENE] --dry-run [--set ...]     (sizes, memory, time; no --out needed)
    multiscale run --resume DIR             (continue a killed run: multiscale.resume)
    multiscale calibrate fe|agents ...      (see `multiscale calibrate fe --help`)
    multiscale scenes                       (the built-in scenes: cells, agents, estimated time)
    multiscale keys                         (every scene key, unit and default: docs/scene-keys.md)
    multiscale inspect OUT                  (a run's summary, warnings and provenance)
    multiscale import-fe SOURCE... --out FE_HISTORY.h5 [--pressure-kpa LIST | --times-are-kpa]
                                            (an FE history made elsewhere, docs/coupling.md)

Bad input ends with one line `multiscale: error: ...` on stderr and exit status 2;
numerical trouble, or a result that fails a check (`multiscale.checks`), with exit status 3;
Ctrl-C with 130, SIGTERM with 143 (multiscale.errors). Nothing written earlier is touched by
a failed run. The failures and their lines are catalogued in docs/extremes.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpi4py import MPI

from .calibrate import agents_main, fe_main
from .checks import check_memory
from .dryrun import describe, estimate
from .errors import OutputError, SceneError, install_sigterm_handler, prepare_agreement, reporting_errors
from .import_fe import convert
from .pipeline import resume_staged, run_staged
from .provenance import provenance_lines, read_run_summary
from .scene import builtin_scenes, load_scene, scene_keys_document



def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="multiscale", description="FE-AB multiscale artery model")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene (FE -> agents -> coupling -> analysis)")
    run.add_argument("scene", nargs="?", default=None,
                     help="scene TOML file or built-in scene name (default: the embedded default)")
    run.add_argument("--out", type=Path, help="output folder (required unless --dry-run or --resume)")
    run.add_argument("--resume", type=Path, metavar="OUT",
                     help="continue the killed run of OUT from its staging folder (same scene, code and ranks)")
    run.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="SECTION.KEY=VALUE", help="override a scene key (repeatable)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace an earlier run's output in --out (swapped in only when complete; "
                          "a folder that is not a run output is never replaced)")
    run.add_argument("--allow-unconverged", action="store_true",
                     help="keep a result that fails a check (not converged, distorted elements, "
                          "agents too coarse): marked in summary.json 'warnings' and table.md")
    run.add_argument("--force", action="store_true",
                     help="run even when the memory estimate exceeds the memory available")
    run.add_argument("--dry-run", action="store_true",
                     help="print what the scene will model (sizes, memory, time) and stop")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument("--lammps-ranks", type=int, metavar="K",
                     help="MPI ranks of the LAMMPS agent stage (= --set agents.lammps_ranks=K)")
    cal = sub.add_parser("calibrate", help="fit material or bond coefficients", add_help=False,
                         usage="multiscale calibrate {fe,agents} [--help | OPTIONS]",
                         description="multiscale calibrate fe --help and multiscale calibrate agents "
                                     "--help list the options of each.")
    cal.add_argument("-h", "--help", action="help", help="show this help message and exit")
    cal.add_argument("model", choices=["fe", "agents"])
    cal.add_argument("rest", nargs=argparse.REMAINDER)
    sub.add_parser("scenes", help="list the built-in scenes with their size and estimated time")
    sub.add_parser("keys", help="print every scene key with unit and default (docs/scene-keys.md)")
    _import_fe_parser(sub)
    ins = sub.add_parser("inspect", help="print a run's summary, warnings and provenance")
    ins.add_argument("out", type=Path, metavar="OUT", help="a run's output folder")
    return p


def _import_fe_parser(sub) -> None:
    imp = sub.add_parser("import-fe", help="convert an FE displacement history made elsewhere into fe_history.h5",
                         description="SOURCE: one .xdmf or .pvd time series, .vtu files in load order, or a "
                         "mesh file followed by one .csv displacement file per step (docs/coupling.md).")
    imp.add_argument("sources", nargs="+", type=Path, metavar="SOURCE")
    imp.add_argument("--out", required=True, type=Path, help="the FE history file to write (.h5)")
    when = imp.add_mutually_exclusive_group(required=True)
    when.add_argument("--pressure-kpa", metavar="LIST", help="lumen pressure of every source step, kPa, comma-separated")
    when.add_argument("--times-are-kpa", action="store_true", help="the time series' times are the pressures in kPa")
    imp.add_argument("--ends", choices=["fixed", "free"], default=None,
                     help="end condition of the FE model (default: from u_x at the end planes; checked)")
    imp.add_argument("--displacement-name", default="displacement", help="nodal displacement field (mm)")
    imp.add_argument("--stress-name", default="stress", help="cell Cauchy stress field (MPa), if any")
    imp.add_argument("--overwrite", action="store_true", help="replace an existing --out file")


def _resume(args) -> int:
    """`run --resume OUT`: the scene comes from the killed run's staging folder."""
    if args.scene is not None or args.overrides or args.out is not None or args.overwrite or args.dry_run:
        raise SceneError("--resume: takes no SCENE, --set, --out, --overwrite or --dry-run (the "
                         "killed run's own scene and folder are used)")
    out = args.resume.resolve()
    summary = resume_staged(out, comm=MPI.COMM_WORLD, progress=not args.no_progress,
                            allow_unconverged=args.allow_unconverged)
    if MPI.COMM_WORLD.rank == 0:
        _print_summary(summary, out)
    return 0


def _run(args) -> int:
    if args.lammps_ranks is not None:
        if args.resume is not None:
            raise SceneError("--lammps-ranks: not with --resume (the killed run's agents.lammps_ranks is used)")
        args.overrides.append(f"agents.lammps_ranks={args.lammps_ranks}")
    if args.resume is not None:
        return _resume(args)
    comm = MPI.COMM_WORLD
    scene = load_scene(args.scene, args.overrides)
    if args.dry_run:
        if comm.rank == 0:
            print(describe(scene))
        return 0
    if args.out is None:
        raise OutputError("--out: an output folder is required (or --dry-run, or --resume OUT)")
    check_memory(scene, args.force)
    out = args.out.resolve()
    summary = run_staged(scene, out, args.overwrite, comm=comm, progress=not args.no_progress,
                         allow_unconverged=args.allow_unconverged)
    if comm.rank == 0:
        _print_summary(summary, out)
    return 0


def _print_summary(summary: dict, out: Path) -> None:
    fe = summary.get("fe", {})
    ab = summary.get("ab", {})
    print(f"scene {summary.get('scene')}: results in {out}")
    print(f"  FE: {fe.get('cells')} cells, {fe.get('dofs')} dofs, ends {fe.get('ends')}, "
          f"inner {fe.get('inner_radius_mm', float('nan')):.4f} mm, "
          f"outer {fe.get('outer_radius_mm', float('nan')):.4f} mm, {fe.get('wall_s', 0):.1f} s")
    if ab:
        print(f"  AB: {ab.get('agents')} agents, {ab.get('bonds')} bonds, "
              f"inner {ab.get('inner_radius_mm', float('nan')):.4f} mm, "
              f"outer {ab.get('outer_radius_mm', float('nan')):.4f} mm, {ab.get('wall_s', 0):.1f} s")
    for name, s in summary.get("stress", {}).items():
        print(f"  {name:15s} FE {s['fe_mean_mpa']:+.4f} MPa  AB {s['ab_mean_mpa']:+.4f} MPa  "
              f"average inaccuracy {s['average_inaccuracy_pct']:.1f} %  "
              f"robust {s['robust_inaccuracy_pct']:.1f} %")


def _inspect(out: Path) -> int:
    summary = read_run_summary(out)
    _print_summary(summary, out.resolve())
    drive = (summary.get("ab") or {}).get("drive") or {}
    if "converged" in drive:
        print(f"  final equilibration converged: {drive['converged']}")
    for warning in summary.get("warnings", []):
        print(f"  warning: {warning}")
    print("\n".join(provenance_lines(summary)))
    return 0


def _command(args) -> int:
    if args.command == "run":
        return _run(args)
    if args.command == "calibrate":
        calibrate = fe_main if args.model == "fe" else agents_main
        return calibrate(args.rest) or 0
    if args.command == "scenes":
        print(scenes_table())
        return 0
    if args.command == "keys":
        print(scene_keys_document(), end="")
        return 0
    if args.command == "inspect":
        return _inspect(args.out)
    if args.command == "import-fe":
        print(convert(args.sources, args.out, pressure_kpa=args.pressure_kpa, times_are_kpa=args.times_are_kpa,
                      ends=args.ends, displacement_name=args.displacement_name, stress_name=args.stress_name,
                      overwrite=args.overwrite))
        return 0
    return 1


def scenes_table() -> str:
    """The built-in scenes, one a line: name, FE cells, agents, estimated time (dry-run)."""
    lines = [f"{'scene':15s} {'FE cells':>9s} {'agents':>11s} {'estimate':>9s}"]
    for name in builtin_scenes():
        e = estimate(load_scene(name))
        seconds = (e["fe_seconds"] or 0) + e["ab_seconds"]
        lines.append(f"{name:15s} {e['fe']['cells'] or '-':>9} {e['agents']:>11,} {seconds:>8.0f}s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    install_sigterm_handler()
    comm = MPI.COMM_WORLD
    prepare_agreement(comm)
    return reporting_errors("multiscale", lambda: _command(args), comm)


if __name__ == "__main__":
    sys.exit(main())
