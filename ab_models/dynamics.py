"""The integrator loops: ``equilibrate`` (FIRE or overdamped relaxation to a force
tolerance), ``overdamped_relax`` (a fixed number of overdamped steps) and
``follow_trajectory`` (carry the agents along a prescribed displacement while they interact).

Each loop takes ``nlist=None`` (a ``NeighbourList`` kept by the caller, or None to build
one for the call); the force pass checks the list's validity and rebuilds it in place.
"""
import time
from dataclasses import dataclass, asdict

import numpy as np
from tqdm import tqdm

from . import integrate_kernels as ik
from .errors import ABInputError, NumericalError
from .fire import fire_init, fire_step, overdamped_step, stable_rate
from .forcefield import characteristic_force
from .forces import check_field, forces_and_stats
from .nlist import list_for

GRADIENT_SAFETY = 1.5  # margin on the increment's strain estimated from the neighbour pairs (follow_trajectory)
METHODS = ("fire", "overdamped")


@dataclass
class EquilibrationReport:
    """converged; iterations (including those of a resumed state); max_force_ratio =
    max|F| / characteristic force; method; characteristic_force_n (N); neighbour_rebuilds
    (list builds during the call, a new list counting one); resumed_from (iteration of the
    given state); wall_s (s)."""
    converged: bool
    iterations: int
    max_force_ratio: float
    method: str
    characteristic_force_n: float
    neighbour_rebuilds: int = 0
    resumed_from: int = 0
    wall_s: float = 0.0

    def as_dict(self):
        return asdict(self)

    def __getitem__(self, key):  # dict-style access
        return getattr(self, key)


@dataclass
class TrajectoryReport:
    """substeps; overdamped iterations in total; final max|F| / characteristic force;
    max_step_mm the displacement cap per step (mm); wall_s (s)."""
    substeps: int
    iterations: int
    max_force_ratio: float
    max_step_mm: float
    wall_s: float

    def as_dict(self):
        return asdict(self)

    def __getitem__(self, key):
        return getattr(self, key)


def _follow_sources(tissue, a=None, displacement=False):
    """Mirror images follow their sources after a position update (``ab_models.symmetry``):
    rows n_real.. of ``a`` (default tissue.positions) are set from their sources. No-op
    for a tissue without images."""
    im = tissue.images
    if im is not None:
        im.apply(tissue.positions if a is None else a, displacement)


def _blowup_check(stats, fchar, it, method):
    if not stats.finite():
        raise NumericalError(f"{method}: forces became NaN/inf at iteration {it} (coincident or exploding "
                             "agents); use a smaller max_step, remove duplicate agents or reduce initial overlaps")
    if stats.max_f_sq > (1e6 * fchar) ** 2:
        raise NumericalError(f"{method}: force blow-up at iteration {it} (max force {np.sqrt(stats.max_f_sq):.3g} N "
                             f"> 1e6 x characteristic force); use a smaller max_step or fewer initial overlaps")


def _check_equilibrate(tissue, field, tol, max_iterations, method, checkpoint, max_step):
    check_field(field)
    if method not in METHODS:
        raise ABInputError(f"equilibrate: method must be 'fire' or 'overdamped', got {method!r}")
    if not (tol > 0 and max_step > 0 and max_iterations >= 0):
        raise ABInputError("equilibrate: tol, max_step must be > 0 and max_iterations >= 0")
    if checkpoint is not None and not callable(checkpoint):
        raise ABInputError("equilibrate: checkpoint must be a callable(tissue, state, iteration), e.g. "
                           "ab_models.checkpoint_writer(path, tissue, field, method); to resume pass "
                           "state=ab_models.load_checkpoint(path, tissue, field, method)")
    if not np.all(np.isfinite(tissue.positions)):
        raise ABInputError("equilibrate: tissue positions contain NaN/inf; fix the input positions")


def equilibrate(tissue, field, tol=1e-3, max_iterations=20000, method="fire", progress=False,
                checkpoint=None, checkpoint_every=1000, max_step=0.05, fire=None, nlist=None, state=None):
    """Relax the mobile axes of the tissue until max_i |F_i| < tol x characteristic force.

    method "fire" (FIRE 2.0, ``fire.fire_step``) or "overdamped" (``fire.overdamped_step``).
    Both bound the largest displacement per step by ``max_step`` x R_min (ISR3D: 0.05 R).
    ``fire``: dict of ``fire.FireParameters`` overrides; ``state``: a ``fire.FireState`` to
    resume from (e.g. ``load_checkpoint``); ``checkpoint``: a callable(tissue, state,
    iteration) called every ``checkpoint_every`` iterations and at the end (e.g.
    ``checkpoint_writer``); ``nlist``: see the module docstring; ``progress``: a tqdm bar.
    Returns an :class:`EquilibrationReport`. Raises NumericalError on NaN/blow-up."""
    _check_equilibrate(tissue, field, tol, max_iterations, method, checkpoint, max_step)
    t0 = time.perf_counter()
    _follow_sources(tissue)
    fchar = characteristic_force(field, tissue.radius)
    rate = stable_rate(field, tissue.radius)
    dmax = max_step * float(tissue.radius.min())
    mobile = np.ascontiguousarray(tissue.mobile)
    f = np.empty_like(tissue.positions)
    resumed = 0 if state is None else int(state.iteration)
    state = fire_init(tissue, field, fire) if state is None else state
    nl, builds = list_for(tissue, nlist, displacement_check=False)
    bar = tqdm(total=max_iterations, initial=resumed, desc=f"equilibrate ({method})", unit="it") if progress else None
    ratio = np.inf
    converged = False
    moved = None  # bound of the displacement since the list's build (forces_and_stats)
    try:
        while True:
            stats = forces_and_stats(tissue, field, nl, f, state.velocity, mobile, moved)
            _blowup_check(stats, fchar, state.iteration, method)
            ratio = np.sqrt(stats.max_f_sq) / fchar
            if ratio < tol:
                converged = True
                break
            if state.iteration >= max_iterations:
                break
            if method == "overdamped":
                step = overdamped_step(tissue.positions, f, stats, mobile, rate, dmax)
            else:
                step = fire_step(state, tissue.positions, f, stats, mobile, dmax)
            _follow_sources(tissue)
            moved = np.sqrt(stats.max_disp_sq) + step
            state.iteration += 1
            if bar is not None and state.iteration % 100 == 0:
                bar.update(100)
                bar.set_postfix(force_ratio=f"{ratio:.2e}")
            if checkpoint is not None and state.iteration % checkpoint_every == 0:
                checkpoint(tissue, state, state.iteration)
    finally:
        if bar is not None:
            bar.close()
    if checkpoint is not None:
        checkpoint(tissue, state, state.iteration)
    return EquilibrationReport(converged=converged, iterations=state.iteration, max_force_ratio=float(ratio),
                               method=method, characteristic_force_n=float(fchar),
                               neighbour_rebuilds=nl.builds - builds, resumed_from=resumed,
                               wall_s=time.perf_counter() - t0)


def overdamped_relax(tissue, field, iterations, max_step=0.05, tol=0.0, f=None, nlist=None):
    """Up to ``iterations`` overdamped steps dx = a F on mobile axes with
    a = min(a_stable, max_step R_min / max|F|), stopping early once max|F| < tol x F_char.
    ``f``: an (M,3) work array; ``nlist`` as in :func:`equilibrate`. Returns (iterations
    done, final max|F| / F_char)."""
    fchar = characteristic_force(field, tissue.radius)
    rate = stable_rate(field, tissue.radius)
    dmax = max_step * float(tissue.radius.min())
    mobile = np.ascontiguousarray(tissue.mobile)
    f = np.empty_like(tissue.positions) if f is None else f
    nl, _ = list_for(tissue, nlist, displacement_check=False)
    n = 0
    moved = None
    while True:
        stats = forces_and_stats(tissue, field, nl, f, f, mobile, moved)  # (F.v, |v|^2 unused)
        _blowup_check(stats, fchar, n, "overdamped")
        fmax = np.sqrt(stats.max_f_sq)
        if fmax < tol * fchar or n >= iterations or fmax == 0:
            return n, fmax / fchar
        step = overdamped_step(tissue.positions, f, stats, mobile, rate, dmax)
        _follow_sources(tissue)
        moved = np.sqrt(stats.max_disp_sq) + step
        n += 1


def _check_increment(tissue, increment, substeps, relax_iterations):
    inc = np.ascontiguousarray(increment, dtype=np.float64)
    if inc.shape != tissue.positions.shape:
        raise ABInputError(f"follow_trajectory: increment must be ({tissue.n_agents},3) mm, got {inc.shape}")
    if not np.all(np.isfinite(inc)):
        raise ABInputError("follow_trajectory: increment contains NaN/inf")
    if int(substeps) < 1 or int(relax_iterations) < 0:
        raise ABInputError("follow_trajectory: substeps must be >= 1 and relax_iterations >= 0")
    return inc


def follow_trajectory(tissue, field, increment, substeps=4, relax_iterations=50, max_step=0.05, tol=0.0,
                      nlist=None):
    """Carry the agents along one FE load step while they interact (the coupling's driver).

    Scheme (operator splitting of ISR3D's trajectory force): the prescribed displacement
    increment (M,3) mm is split into ``substeps`` equal parts; for each part every agent
    (mobile or not, all axes) is moved by increment/substeps, then up to
    ``relax_iterations`` overdamped steps let the interaction forces act on the mobile
    axes, each step moving no agent more than ``max_step`` x R_min (stopping early when
    max|F| < tol x F_char). ``tissue.reference`` is not changed. ``nlist`` as in
    :func:`equilibrate`. Returns a :class:`TrajectoryReport`.

    Skin check relative to the prescribed motion: the list's build positions are carried
    along with the increment (``NeighbourList.carry``), so only the displacement caused by
    the interactions counts, and the strain of the increment (its Lipschitz constant at
    the neighbour scale, times GRADIENT_SAFETY) shrinks the allowed displacement
    (``NeighbourList.limit2``)."""
    check_field(field)
    inc = _check_increment(tissue, increment, substeps, relax_iterations)
    if tissue.images is not None:  # images move with their sources' increments
        inc = inc.copy()
        _follow_sources(tissue, inc, displacement=True)
        _follow_sources(tissue)
    t0 = time.perf_counter()
    f = np.empty_like(tissue.positions)
    total = 0
    ratio = np.nan
    nl, _ = list_for(tissue, nlist)
    grad = GRADIENT_SAFETY * ik.pair_gradient_bound(tissue.positions, inc, nl.ptr, nl.nbr)
    n_sub = int(substeps)
    for _ in range(n_sub):
        ik.add_all(tissue.positions, inc, 1.0 / n_sub)
        _follow_sources(tissue)
        nl.carry(tissue, inc, 1.0 / n_sub, grad / n_sub)
        n, ratio = overdamped_relax(tissue, field, int(relax_iterations), max_step, tol, f, nlist=nl)
        total += n
    return TrajectoryReport(substeps=n_sub, iterations=total, max_force_ratio=float(ratio),
                            max_step_mm=max_step * float(tissue.radius.min()), wall_s=time.perf_counter() - t0)
