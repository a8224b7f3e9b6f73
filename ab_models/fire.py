"""FIRE 2.0 (Guenole et al. 2020) and overdamped steps: the integrator state and one step,
separate from the loops of ``dynamics`` (which own tolerance, iteration cap, blow-up check,
checkpoints and progress).

Unit masses; the time unit is 1/sqrt(z k_char) with z = ``COORDINATION`` and k_char
``forcefield.characteristic_stiffness`` (N/mm). Both steps bound the largest displacement
of an agent per step by ``max_displacement`` (mm).
"""
from dataclasses import dataclass

import numpy as np

from . import integrate_kernels as ik
from .forcefield import characteristic_stiffness

COORDINATION = 12.0  # stiffness scale multiplier for step-size bounds


@dataclass(frozen=True)
class FireParameters:
    """FIRE constants: time steps dt0 (start), dtmax, dtmin in the time unit above; nmin
    downhill steps before dt grows by finc; fdec on an uphill step; mixing alpha starts
    at astart and decays by falpha."""
    dt0: float           # first time step
    dtmax: float         # largest time step
    dtmin: float         # smallest time step
    nmin: int = 5        # downhill steps before dt grows
    finc: float = 1.1    # dt growth factor
    fdec: float = 0.5    # dt factor on an uphill step
    astart: float = 0.1  # alpha after an uphill step
    falpha: float = 0.99  # alpha decay per growing step


@dataclass
class FireState:
    """FIRE's state between steps: velocity (M,3) (mm per time unit), iteration count, time
    step dt, mixing alpha, downhill steps n_pos in a row, and the parameters."""
    velocity: np.ndarray
    iteration: int
    dt: float
    alpha: float
    n_pos: int
    params: FireParameters


def time_unit(field, radius):
    """1/sqrt(COORDINATION k_char) for unit masses (radius mm, scalar or (M,))."""
    return 1.0 / np.sqrt(COORDINATION * characteristic_stiffness(field, radius))


def stable_rate(field, radius):
    """The overdamped steps' largest stable rate dx/dF (mm/N): 1/(COORDINATION k_char)."""
    return 1.0 / (COORDINATION * characteristic_stiffness(field, radius))


def fire_init(tissue, field, fire=None):
    """A fresh :class:`FireState` for the tissue: zero velocity, dt = dt0. Defaults: dt0,
    dtmax, dtmin = 0.1, 1 and 1e-3 time units (``time_unit``); ``fire`` a dict overriding
    any FireParameters field (time steps as absolute values)."""
    tchar = time_unit(field, tissue.radius)
    values = dict(dt0=0.1 * tchar, dtmax=1.0 * tchar, dtmin=1e-3 * tchar)
    values.update(fire or {})
    p = FireParameters(**values)
    return FireState(velocity=np.zeros_like(tissue.positions), iteration=0, dt=p.dt0, alpha=p.astart, n_pos=0,
                     params=p)


def _adapt(state, stats):
    """FIRE's dt/alpha update from the power F.v; returns (dt, reset: the step was uphill)."""
    p = state.params
    dt = state.dt
    reset = not stats.f_dot_v > 0
    if not reset:
        state.n_pos += 1
        if state.n_pos > p.nmin:
            state.dt = dt = min(dt * p.finc, p.dtmax)
            state.alpha *= p.falpha
    else:
        state.n_pos = 0
        state.dt = dt = max(dt * p.fdec, p.dtmin)
        state.alpha = p.astart
    return dt, reset


def fire_step(state, positions, forces, stats, mobile, max_displacement):
    """One FIRE step from the forces (M,3) N at the current positions (M,3) mm (moved in
    place) and their ``forces.ForceStats``; mobile (M,3) bool. Updates ``state``. Returns
    an upper bound (mm) of the largest displacement of an agent in the step.

    The mixing ratio |v + dt F| / |F| comes from the fused sums. Step cap: |v_new_i| <=
    (1 - alpha)(max|v| + dt max|F|) + alpha ratio max|F| (max|v| = 0 after a reset); if that
    bound keeps every step below max_displacement, update and move are one pass
    (bit-identical to the two-pass path with scale 1); else the exact max|v_new| sets the
    scale. An uphill step first moves back by dt/2 |v| <= dt/2 max|v|."""
    dt, reset = _adapt(state, stats)
    v = state.velocity
    fmax = np.sqrt(stats.max_f_sq)
    ff = stats.f_sq
    vv = dt * dt * ff if reset else stats.v_sq + 2.0 * dt * stats.f_dot_v + dt * dt * ff
    ratio_vf = np.sqrt(max(vv, 0.0) / ff) if ff > 0 else 0.0
    alpha = state.alpha
    vbound = (1.0 - alpha) * ((0.0 if reset else np.sqrt(stats.max_v_sq)) + dt * fmax) + alpha * ratio_vf * fmax
    back = 0.5 * dt * np.sqrt(stats.max_v_sq) if reset else 0.0
    if dt * vbound * (1.0 + 1e-9) <= max_displacement:
        ik.fire_step(positions, v, forces, mobile, dt, alpha, ratio_vf, reset)
        step = dt * vbound
    else:
        vmax2 = ik.fire_update(positions, v, forces, mobile, dt, alpha, ratio_vf, reset)
        step = dt * np.sqrt(vmax2)
        ik.fire_move(positions, v, mobile, dt, max_displacement / step if step > max_displacement else 1.0)
        step = min(step, max_displacement)
    return _with_rounding(back + step)


def _with_rounding(step):
    """A displacement bound (mm) widened by the rounding of the position updates."""
    return float(step) * (1.0 + 1e-9) + 1e-12


def overdamped_step(positions, forces, stats, mobile, rate, max_displacement):
    """One steepest-descent step dx = a F on mobile axes, a = min(rate, max_displacement /
    max|F|) (rate mm/N, ``stable_rate``). Returns an upper bound (mm) of the largest
    displacement of an agent in the step (a max|F|)."""
    fmax = np.sqrt(stats.max_f_sq)
    a = min(rate, max_displacement / fmax)
    ik.axpy_masked(positions, forces, mobile, a)
    return _with_rounding(a * fmax)
