"""The paper's pressurisation experiment (§2.4): both end conditions, one report.

    python -m multiscale.experiments.pressurization --ends both --scale default --out DIR
    mpirun --allow-run-as-root -n 2 .venv/bin/python -m multiscale.experiments.pressurization ...

--scale picks the scene: `default` (the embedded default scene, a few minutes here),
`paper` (the paper's full scale: 1.77M agents of radius 0.015 mm), `coarse` (the test scene),
or a path to a scene TOML. Each case runs like `multiscale run` into DIR/fixed and DIR/free
(staged, swapped in when complete); DIR/report.md puts both tables beside the paper's, with
the radii at every load step and each case's pictures (renders, heatmaps, radii plot).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mpi4py import MPI

from multiscale.atomic import write_json, write_text
from multiscale.checks import check_memory
from multiscale.errors import (OutputError, install_sigterm_handler, on_root, prepare_agreement,
                              reporting_errors)
from multiscale.pipeline import run_staged
from multiscale.report import case_markdown
from multiscale.scene import load_scene

SCALES = {"default": "default", "paper": "paper_{ends}", "coarse": "coarse"}


def scene_for(scale: str, ends: str, overrides: list[str]):
    name = SCALES.get(scale, scale).format(ends=ends)
    return load_scene(name, [*overrides, f"loading.ends={ends}"])


def report_markdown(summaries: dict[str, dict], title: str, out: Path | None = None) -> str:
    """DIR/report.md: per end condition its table beside the paper's, the radii at every
    load step and the pictures of DIR/<ends>/ (`multiscale.report.case_markdown`)."""
    lines = [f"# {title}", ""]
    for ends, s in summaries.items():
        lines += case_markdown(s, ends, out / ends if out is not None else None, prefix=f"{ends}/")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ends", choices=["fixed", "free", "both"], default="both")
    p.add_argument("--scale", default="default", help="default | paper | coarse | SCENE.toml")
    p.add_argument("--out", type=Path, default=Path("out/pressurization"))
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--allow-unconverged", action="store_true",
                   help="keep results that fail a check (marked in the report and summaries)")
    p.add_argument("--force", action="store_true", help="run even when the memory estimate exceeds "
                   "the memory available")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    comm = MPI.COMM_WORLD
    install_sigterm_handler()
    prepare_agreement(comm)
    cases = ["fixed", "free"] if args.ends == "both" else [args.ends]
    t0 = time.perf_counter()

    def run_cases() -> int:
        if args.out.exists() and not args.out.is_dir():
            raise OutputError(f"--out {args.out} exists and is not a folder")
        scenes = {ends: scene_for(args.scale, ends, args.overrides) for ends in cases}
        for scene in scenes.values():
            check_memory(scene, args.force)
        summaries = {ends: run_staged(scene, args.out / ends, args.overwrite, comm, not args.no_progress,
                                      allow_unconverged=args.allow_unconverged)
                     for ends, scene in scenes.items()}

        def write_report() -> None:
            pressure = scenes[cases[0]]["loading"]["pressure_kpa"]
            title = f"Pressurisation to {pressure:g} kPa, scale '{args.scale}'"
            write_text(args.out / "report.md", report_markdown(summaries, title, args.out))
            write_json(args.out / "summaries.json", {"cases": summaries,
                                                     "wall_s": time.perf_counter() - t0})
            print((args.out / "report.md").read_text())

        on_root(comm, write_report)
        return 0

    return reporting_errors("pressurization", run_cases, comm)


if __name__ == "__main__":
    sys.exit(main())
