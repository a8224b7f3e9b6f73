"""Driving an agent tissue by an FE displacement history (paper §2.3).

For each FE load step s = 1..S−1 the agents move by their interpolated displacement
increment ΔU_s = W·(U_s − U_{s−1}) while they interact (``ab_models.follow_trajectory``, the
operator-split form of ISR3D's trajectory force). After the last step the lumen agents
(those the caller's ``near_lumen`` callback marks within ``lumen_depth`` of the lumen, in the
reference configuration) are put exactly at their FE-interpolated final positions and fixed
on all axes; with ``ends="fixed"`` the agents within one agent diameter of either end plane
of the FE mesh are put at their interpolated x and fixed axially; then the rest are
equilibrated (``ab_models.equilibrate``). The wall's shape enters only through
``near_lumen``, so any vessel geometry drives the same way.

A tissue with mirror images (``tissue.images``, ``ab_models.symmetry``) is driven through its
real agents only: the operator has one row per real agent, and the images' increments and
positions are their sources' mirrored ones; lumen and end fixing apply to real agents (the
images follow). With ``mirror_ends`` the end agents are not fixed: the tissue's images
across the end planes make those planes symmetry planes instead.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import ab_models
import numpy as np
from ab_models.checkpoint import checkpoint_attrs
import scipy.sparse as sp
from tqdm import tqdm

from .errors import CouplingError
from .fe_history import FEHistory
from .interpolation import TrilinearInterpolation, apply_operator

ENDS = ("free", "fixed")


@dataclass
class DriveReport:
    """What driving did. Times in s, distances in mm.

    steps: per FE load step {step, load, wall_s, iterations, max_force_ratio, max_deviation_mm};
    max_deviation_mm: largest |agent − FE-interpolated position| over all steps while driving;
    final_max_deviation_mm / final_rms_deviation_mm: after equilibration (all agents);
    final_max_radial_deviation_mm: the same for r only; lumen_agents, end_agents: how many were
    fixed; equilibration: the ab_models equilibration report as a dict (its neighbour_rebuilds
    counted from builds_before_equilibrate, the list's build count when it started, so that a
    resumed equilibration reports what the uninterrupted one would)."""

    steps: list = field(default_factory=list)
    max_deviation_mm: float = 0.0
    final_max_deviation_mm: float = float("nan")
    final_rms_deviation_mm: float = float("nan")
    final_max_radial_deviation_mm: float = float("nan")
    lumen_agents: int = 0
    end_agents: int = 0
    lumen_depth_mm: float = 0.0
    equilibration: dict = field(default_factory=dict)
    converged: bool = False
    drive_wall_s: float = 0.0
    equilibrate_wall_s: float = 0.0
    wall_s: float = 0.0
    builds_before_equilibrate: int = 0

    def as_dict(self) -> dict:
        return asdict(self)

    def __getitem__(self, key):
        return getattr(self, key)


def _report_as_dict(report) -> dict:
    if report is None:
        return {}
    if hasattr(report, "as_dict"):
        return dict(report.as_dict())
    if isinstance(report, dict):
        return dict(report)
    return {k: getattr(report, k) for k in ("converged", "iterations", "max_force_ratio") if hasattr(report, k)}


class _Applier:
    """W·values for a csr_matrix or a TrilinearInterpolation, (N,3) → (M,3)."""

    def __init__(self, operator, images=None):
        self.images = images
        if isinstance(operator, TrilinearInterpolation):
            self.shape = operator.shape
            self._interp = operator
            self._W = operator.matrix
        elif sp.issparse(operator):
            self.shape = operator.shape
            self._interp = None
            self._W = operator.tocsr()
        else:
            raise CouplingError(f"operator must be a scipy.sparse matrix (coupling.interpolation_operator) or a "
                                f"TrilinearInterpolation, got {type(operator).__name__}")
        self._out = None

    def __call__(self, values):
        """Displacements (N,3) -> (M,3) for every tissue agent (images mirrored)."""
        out = self.real(values)
        return out if self.images is None else self.images.extend(out, displacement=True)

    def real(self, values):
        """(N,3) -> (rows of W, 3): the real agents only."""
        if self._interp is not None:
            if self._out is None:
                self._out = np.empty((self.shape[0], 3))
            return self._interp.apply(values, out=self._out).copy()
        return apply_operator(self._W, values)


def _check_inputs(tissue, history, W: _Applier, ends, near_lumen, lumen_depth):
    if ends not in ENDS:
        raise CouplingError(f"ends must be one of {ENDS}, got {ends!r}")
    if not isinstance(history, FEHistory):
        raise CouplingError(f"history must be a coupling.FEHistory (coupling.read_fe_history), got {type(history).__name__}")
    M = tissue.n_real
    N = history.nodes.shape[0]
    if W.shape != (M, N):
        raise CouplingError(f"operator has shape {W.shape}, expected ({M} agents, {N} FE nodes): build it on "
                            "tissue.reference with the FE history's mesh")
    if not callable(near_lumen):
        raise CouplingError(f"near_lumen must be a function (points (M,3) mm, depth mm) -> (M,) bool, got "
                            f"{type(near_lumen).__name__}")
    if lumen_depth is not None and not (np.isfinite(lumen_depth) and lumen_depth > 0):
        raise CouplingError(f"lumen_depth must be a positive depth in mm (or None for one agent diameter), got {lumen_depth}")
    # The operator's rows must be the agents in tissue order: W·X_nodes reproduces tissue.reference
    # (exactly for points inside a cell, within the snap distance for snapped points).
    ref_from_w = W.real(history.nodes)
    dev = np.linalg.norm(ref_from_w - tissue.reference[:M], axis=1).max() if M else 0.0
    if dev > float(np.min(tissue.radius)):
        raise CouplingError(f"operator rows do not match tissue.reference (an agent is {dev:.3g} mm from where W puts it); "
                            "build the operator on tissue.reference (the tissue's own agent order), not on the seeded points")


class _Checkpoints:
    """The drive's checkpoint files in one folder (``drive_tissue(checkpoint_dir=...)``):
    ``drive-step-SSSS.h5`` after each load step and ``equilibrate.h5`` during the final
    equilibration (``ab_models.checkpoint``; the report so far in their ``attrs``)."""

    FINAL = "equilibrate.h5"

    def __init__(self, folder, tissue, field, nlist, on_checkpoint):
        self.folder = None if folder is None else Path(folder)
        self.tissue, self.field, self.nlist = tissue, field, nlist
        self.on_checkpoint = on_checkpoint
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)

    def step_path(self, step: int) -> Path:
        return self.folder / f"drive-step-{step:04d}.h5"

    def save_step(self, step: int, report: DriveReport) -> None:
        if self.folder is None:
            return
        path = self.step_path(step)
        ab_models.save_state(path, self.tissue, self.field, self.nlist, attrs=_report_attrs(report))
        self._saved(path)

    def _saved(self, path: Path) -> None:
        if self.on_checkpoint is not None:
            self.on_checkpoint(path)

    def last_step(self, n_steps: int) -> int:
        """The last load step with a checkpoint (0: none)."""
        if self.folder is None:
            return 0
        return max((s for s in range(1, n_steps) if self.step_path(s).is_file()), default=0)

    def final_writer(self, report: DriveReport, method: str):
        """An ``equilibrate(checkpoint=...)`` callable writing FINAL (None without a folder)."""
        if self.folder is None:
            return None
        path = self.folder / self.FINAL
        write = ab_models.checkpoint_writer(path, self.tissue, self.field, method, self.nlist,
                                            attrs=_report_attrs(report))

        def checkpoint(tissue, state, iteration):
            write(tissue, state, iteration)
            self._saved(path)
        return checkpoint


def _report_attrs(report: DriveReport) -> dict:
    """The report's fields a resumed drive continues from (JSON-able)."""
    return {"steps": report.steps, "max_deviation_mm": report.max_deviation_mm,
            "builds_before_equilibrate": report.builds_before_equilibrate}


def _follow_history(tissue, field, history: FEHistory, W: _Applier, report: DriveReport, substeps: int,
                    relax_iterations: int, progress: bool, nlist, first: int = 1, on_step=None,
                    checkpoints: _Checkpoints | None = None) -> None:
    """Move the agents through the FE load steps first..S-1 (``ab_models.follow_trajectory``),
    recording each step in ``report``; after each but the last, ``on_step(step, pressure_kpa,
    tissue)``; after each, the step's checkpoint."""
    disp = history.displacement
    bar = tqdm(total=disp.shape[0] - 1, initial=first - 1, desc="drive (FE load steps)",
               unit="step") if progress else None
    try:
        for s in range(first, disp.shape[0]):
            t0 = time.perf_counter()
            increment = W(disp[s] - disp[s - 1])
            tr = ab_models.follow_trajectory(tissue, field, increment, substeps=substeps,
                                             relax_iterations=relax_iterations, nlist=nlist)
            target = tissue.reference + W(disp[s])
            dev = float(np.linalg.norm(tissue.positions - target, axis=1).max()) if tissue.n_agents else 0.0
            # (images deviate exactly as their sources: the maximum is that of the real agents)
            if not np.isfinite(dev):
                raise ab_models.NumericalError(f"agent positions became NaN/inf at FE load step {s}; "
                                               "use more substeps or relax_iterations, or check the force field")
            report.max_deviation_mm = max(report.max_deviation_mm, dev)
            tr_d = _report_as_dict(tr)
            report.steps.append({"step": s, "load": float(history.load[s]), "wall_s": time.perf_counter() - t0,
                                 "iterations": int(tr_d.get("iterations", 0)),
                                 "max_force_ratio": float(tr_d.get("max_force_ratio", np.nan)),
                                 "max_deviation_mm": dev})
            if on_step is not None and s < disp.shape[0] - 1:
                on_step(s, float(history.pressure_mpa[s]) * 1e3, tissue)
            if checkpoints is not None:
                checkpoints.save_step(s, report)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(deviation_mm=f"{dev:.2e}")
    finally:
        if bar is not None:
            bar.close()


def held_agents(tissue, history: FEHistory, near_lumen, depth: float, diameter: float,
                fix_ends: bool) -> tuple[np.ndarray, np.ndarray]:
    """The agents the final equilibration holds: (lumen (M,) bool, ends (M,) bool) over all
    ``tissue`` agents (images False). Lumen: the real agents ``near_lumen`` within ``depth``
    mm in the reference state (held in all components); ends, with ``fix_ends``: those within
    one ``diameter`` mm of the FE mesh's end planes (held axially)."""
    real = np.arange(tissue.n_agents) < tissue.n_real
    lumen = np.asarray(near_lumen(tissue.reference, depth), bool) & real
    end = np.zeros(tissue.n_agents, bool)
    if fix_ends:
        x0, x1 = float(history.nodes[:, 0].min()), float(history.nodes[:, 0].max())
        xr = tissue.reference[:, 0]
        end = ((xr <= x0 + diameter) | (xr >= x1 - diameter)) & real
    return lumen, end


def _fix_lumen_and_ends(tissue, final: np.ndarray, history: FEHistory, near_lumen, depth: float,
                        diameter: float, fix_ends: bool) -> tuple[int, int]:
    """Put the lumen agents (``held_agents``) at their final FE-interpolated positions and
    fix them; with ``fix_ends`` put the end agents at their interpolated x and fix them
    axially. ``final`` (M,3) mm: the interpolated final positions of every tissue agent.
    Returns (lumen agents, end agents)."""
    lumen, end = held_agents(tissue, history, near_lumen, depth, diameter, fix_ends)
    tissue.positions[lumen] = final[lumen]
    tissue.mobile[lumen] = False
    tissue.positions[end, 0] = final[end, 0]
    tissue.mobile[end, 0] = False
    n_end = int(end.sum())
    if tissue.images is not None:
        tissue.images.apply(tissue.positions)
    tissue.invalidate()
    return int(lumen.sum()), n_end


def drive_tissue(tissue, field, history: FEHistory, operator, *, ends: str,
                 near_lumen: Callable[[np.ndarray, float], np.ndarray], lumen_depth: float | None = None,
                 substeps: int = 4, relax_iterations: int = 50,
                 tol: float = 1e-3, max_iterations: int = 20000, progress: bool = True,
                 method: str = "fire", mirror_ends: bool = False, nlist=None, on_step=None,
                 checkpoint_dir=None, checkpoint_every: int = 1000, on_checkpoint=None) -> DriveReport:
    """Drive ``tissue`` (ab_models.Tissue, changed in place) along the FE history (paper §2.3).

    operator: W (M real agents × N FE nodes) built on ``tissue.reference[:tissue.n_real]``
    (images excluded; a csr_matrix from
    :func:`coupling.interpolation_operator` or a :class:`TrilinearInterpolation`).
    ends: "free" or "fixed" (agents within one diameter of the FE mesh's end planes x = x_min
    and x = x_max fixed axially at their interpolated x). near_lumen(points (M,3) mm,
    depth mm) -> (M,) bool: the points within ``depth`` of the vessel's lumen surface (the
    wall geometry's test, e.g. r < R_i + depth for a tube); lumen_depth in mm (None: one agent
    diameter, 2·max radius). substeps, relax_iterations:
    per load step, passed to ``ab_models.follow_trajectory``; tol, max_iterations, method:
    the final ``ab_models.equilibrate``. mirror_ends: the tissue has images across the end
    planes (ends must be "fixed"); end agents are then left free. nlist: the tissue's
    ``ab_models.NeighbourList`` to keep using (None: one is built here and used for every
    step). on_step(step, pressure_kpa, tissue): called after each load step's relaxation
    with the history's step index (1..S-1), its lumen pressure (kPa) and the tissue
    (mirrored, positions in mm; read it, do not change it); for the last step after the
    final equilibration. checkpoint_dir: a folder for checkpoints
    (after each load step, and every ``checkpoint_every`` iterations of the final
    equilibration); a drive given a folder that holds checkpoints of the same tissue
    resumes from the latest and ends exactly as the uninterrupted drive (times aside);
    on_checkpoint(path) is called after each checkpoint is written. Returns a
    :class:`DriveReport`.
    """
    t_start = time.perf_counter()
    W = _Applier(operator, tissue.images)
    _check_inputs(tissue, history, W, ends, near_lumen, lumen_depth)
    if mirror_ends and ends != "fixed":
        raise CouplingError("mirror_ends needs ends='fixed' (the end planes stay in place only then)")
    diameter = 2.0 * float(np.max(tissue.radius))
    depth = diameter if lumen_depth is None else float(lumen_depth)
    report = DriveReport(lumen_depth_mm=depth)
    if nlist is None:
        nlist = ab_models.NeighbourList(tissue)
    checkpoints = _Checkpoints(checkpoint_dir, tissue, field, nlist, on_checkpoint)
    first = checkpoints.last_step(history.n_steps)
    final_checkpoint = checkpoints.folder is not None and (checkpoints.folder / checkpoints.FINAL).is_file()
    if first and not final_checkpoint:
        _resume_report(report, ab_models.load_state(checkpoints.step_path(first), tissue, field, nlist))
    if not final_checkpoint:
        _follow_history(tissue, field, history, W, report, substeps, relax_iterations, progress, nlist,
                        first + 1, on_step, checkpoints)
    report.drive_wall_s = time.perf_counter() - t_start

    final = tissue.reference + W(history.displacement[-1])
    report.lumen_agents, report.end_agents = _fix_lumen_and_ends(
        tissue, final, history, near_lumen, depth, diameter, fix_ends=ends == "fixed" and not mirror_ends)
    t0 = time.perf_counter()
    state = None
    if final_checkpoint:
        path = checkpoints.folder / checkpoints.FINAL
        state = ab_models.load_checkpoint(path, tissue, field, method, nlist=nlist)
        _resume_report(report, checkpoint_attrs(path))
    else:
        report.builds_before_equilibrate = nlist.builds
    eq = ab_models.equilibrate(tissue, field, tol=tol, max_iterations=max_iterations, method=method,
                               progress=progress, nlist=nlist, state=state,
                               checkpoint=checkpoints.final_writer(report, method),
                               checkpoint_every=checkpoint_every)
    report.equilibrate_wall_s = time.perf_counter() - t0
    _final_report(report, eq, nlist, tissue, final)
    if on_step is not None:
        last = history.n_steps - 1
        on_step(last, float(history.pressure_mpa[last]) * 1e3, tissue)
    report.wall_s = time.perf_counter() - t_start
    return report


def _resume_report(report: DriveReport, attrs: dict) -> None:
    """The report's fields saved with a checkpoint (``_report_attrs``)."""
    report.steps = list(attrs["steps"])
    report.max_deviation_mm = float(attrs["max_deviation_mm"])
    report.builds_before_equilibrate = int(attrs["builds_before_equilibrate"])


def _final_report(report: DriveReport, eq, nlist, tissue, final: np.ndarray) -> None:
    """The equilibration's report and the final deviations from the FE positions ``final``."""
    # resumed_from is left out: the report is that of the whole equilibration
    report.equilibration = {k: v for k, v in _report_as_dict(eq).items()
                            if isinstance(v, (int, float, str, bool)) and k != "resumed_from"}
    report.equilibration["neighbour_rebuilds"] = nlist.builds - report.builds_before_equilibrate
    report.converged = bool(report.equilibration.get("converged", False))
    n = tissue.n_real
    d = tissue.positions[:n] - final[:n]
    if n:
        report.final_max_deviation_mm = float(np.linalg.norm(d, axis=1).max())
        report.final_rms_deviation_mm = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
        r_ab = np.hypot(tissue.positions[:n, 1], tissue.positions[:n, 2])
        r_fe = np.hypot(final[:n, 1], final[:n, 2])
        report.final_max_radial_deviation_mm = float(np.abs(r_ab - r_fe).max())
