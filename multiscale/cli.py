"""The `multiscale` command.

    multiscale run [SCENE] --out DIR [--set section.key=value ...] [--overwrite] [--dry-run]
    multiscale run --resume DIR             (continue a killed run: multiscale.resume)
    multiscale calibrate fe|agents ...      (see `multiscale calibrate fe --help`)
    multiscale scenes                       (list the built-in scenes)
    multiscale keys                         (every scene key, unit and default: docs/scene-keys.md)

Bad input ends with one line `multiscale: error: ...` on stderr and exit status 2;
numerical trouble with exit status 3. Nothing written earlier is touched by a failed run.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpi4py import MPI

from .calibrate import agents_main, fe_main
from .dryrun import describe
from .errors import SceneError, reporting_errors
from .pipeline import resume_staged, run_staged
from .scene import builtin_scenes, load_scene, scene_keys_document



def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="multiscale", description="FE-AB multiscale artery model")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene (FE -> agents -> coupling -> analysis)")
    run.add_argument("scene", nargs="?", default=None,
                     help="scene TOML file or built-in scene name (default: the embedded default)")
    run.add_argument("--out", type=Path, help="output folder (required unless --resume)")
    run.add_argument("--resume", type=Path, metavar="OUT",
                     help="continue the killed run of OUT from its staging folder (same scene, code and ranks)")
    run.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="SECTION.KEY=VALUE", help="override a scene key (repeatable)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace an earlier run in --out (swapped in only when complete)")
    run.add_argument("--dry-run", action="store_true",
                     help="print what the scene will model (sizes, memory, time) and stop")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    cal = sub.add_parser("calibrate", help="fit material or bond coefficients", add_help=False)
    cal.add_argument("model", choices=["fe", "agents"])
    cal.add_argument("rest", nargs=argparse.REMAINDER)
    sub.add_parser("scenes", help="list the built-in scenes")
    sub.add_parser("keys", help="print every scene key with unit and default (docs/scene-keys.md)")
    return p


def _resume(args) -> int:
    """`run --resume OUT`: the scene comes from the killed run's staging folder."""
    if args.scene is not None or args.overrides or args.out is not None or args.overwrite or args.dry_run:
        raise SceneError("--resume: takes no SCENE, --set, --out, --overwrite or --dry-run (the "
                         "killed run's own scene and folder are used)")
    out = args.resume.resolve()
    summary = resume_staged(out, comm=MPI.COMM_WORLD, progress=not args.no_progress)
    if MPI.COMM_WORLD.rank == 0:
        _print_summary(summary, out)
    return 0


def _run(args) -> int:
    if args.resume is not None:
        return _resume(args)
    if args.out is None and not args.dry_run:
        raise SceneError("--out: required (the output folder), or --resume OUT")
    comm = MPI.COMM_WORLD
    scene = load_scene(args.scene, args.overrides)
    if args.dry_run:
        if comm.rank == 0:
            print(describe(scene))
        return 0
    out = args.out.resolve()
    summary = run_staged(scene, out, args.overwrite, comm=comm, progress=not args.no_progress)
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


def _command(args) -> int:
    if args.command == "run":
        return _run(args)
    if args.command == "calibrate":
        calibrate = fe_main if args.model == "fe" else agents_main
        return calibrate(args.rest) or 0
    if args.command == "scenes":
        print("\n".join(builtin_scenes()))
        return 0
    if args.command == "keys":
        print(scene_keys_document(), end="")
        return 0
    return 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    return reporting_errors("multiscale", lambda: _command(args))


if __name__ == "__main__":
    sys.exit(main())
