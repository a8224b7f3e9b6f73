"""Numba kernels of the integrators (FIRE, overdamped). Reductions are summed over a fixed
number of chunks and then serially, so the result is independent of the thread count."""
import math

import numpy as np
from numba import njit, prange

NCHUNK = 64


@njit(cache=True, inline="always")
def chunk_bounds(c, m):
    """Agents lo..hi-1 of chunk c of NCHUNK fixed chunks of m agents."""
    size = (m + NCHUNK - 1) // NCHUNK
    return c * size, min(m, (c + 1) * size)


@njit(cache=True, inline="always")
def chunk_max(part):
    """Largest of the per-chunk maxima, in chunk order (NaN propagates)."""
    mx = 0.0
    for c in range(part.shape[0]):
        if not part[c] <= mx:
            mx = part[c]
    return mx


@njit(cache=True, parallel=True)
def axpy_masked(x, y, mobile, a):
    """x += a y on mobile axes."""
    m = x.shape[0]
    for i in prange(m):
        for k in range(3):
            if mobile[i, k]:
                x[i, k] += a * y[i, k]


@njit(cache=True, parallel=True)
def add_all(x, y, a):
    """x += a y on every axis (prescribed displacement)."""
    m = x.shape[0]
    for i in prange(m):
        for k in range(3):
            x[i, k] += a * y[i, k]


@njit(cache=True, inline="always")
def _squared_distance(x, x0, i):
    """|x_i - x0_i|^2."""
    s = 0.0
    for k in range(3):
        d = x[i, k] - x0[i, k]
        s += d * d
    return s


@njit(cache=True, parallel=True)
def max_displacement2(x, x0):
    """max_i |x_i - x0_i|^2."""
    part = np.zeros(NCHUNK)
    for c in prange(NCHUNK):
        mx = 0.0
        lo, hi = chunk_bounds(c, x.shape[0])
        for i in range(lo, hi):
            s = _squared_distance(x, x0, i)
            if not s <= mx:
                mx = s
        part[c] = mx
    return chunk_max(part)


@njit(cache=True, inline="always")
def _fire_velocity(x, v, f, i, a, dt, alpha, b, reset):
    """FIRE's new velocity of agent i on axis a, (1 - alpha)(v + dt F) + b F with b = alpha
    |v + dt F| / |F|; if ``reset`` (uphill step) first x -= dt/2 v and v = 0."""
    va = v[i, a]
    if reset:
        x[i, a] -= 0.5 * dt * va
        va = 0.0
    return (1.0 - alpha) * (va + dt * f[i, a]) + b * f[i, a]


@njit(cache=True, parallel=True)
def fire_update(x, v, f, mobile, dt, alpha, ratio, reset):
    """One fused FIRE velocity update on mobile axes (0 elsewhere): if ``reset``, first
    x -= dt/2 v and v = 0 (uphill step); then v = (1 - alpha)(v + dt F) + alpha ratio F.
    Returns max_i |v_i|^2 (chunked). ratio = |v + dt F| / |F| is computed by the caller
    from the force kernel's sums (no separate pass)."""
    part = np.zeros(NCHUNK)
    b = alpha * ratio
    for c in prange(NCHUNK):
        mx = 0.0
        lo, hi = chunk_bounds(c, f.shape[0])
        for i in range(lo, hi):
            s = 0.0
            for a in range(3):
                if mobile[i, a]:
                    va = _fire_velocity(x, v, f, i, a, dt, alpha, b, reset)
                    v[i, a] = va
                    s += va * va
                else:
                    v[i, a] = 0.0
            if not s <= mx:
                mx = s
        part[c] = mx
    return chunk_max(part)


@njit(cache=True, parallel=True)
def fire_move(x, v, mobile, dt, scale):
    """v *= scale, x += dt v on mobile axes."""
    m = x.shape[0]
    for i in prange(m):
        for k in range(3):
            if mobile[i, k]:
                va = v[i, k] * scale
                v[i, k] = va
                x[i, k] += dt * va


@njit(cache=True, parallel=True)
def pair_gradient_bound(x, inc, ptr, nbr):
    """max over neighbour-list entries (i, j) of |inc_i - inc_j| / |x_i - x_j|: the
    Lipschitz constant of a prescribed displacement increment at the neighbour scale
    (chunked max; NaN propagates)."""
    part = np.zeros(NCHUNK)
    for c in prange(NCHUNK):
        mx = 0.0
        lo, hi = chunk_bounds(c, x.shape[0])
        for i in range(lo, hi):
            for e in range(ptr[i], ptr[i + 1]):
                j = nbr[e]
                d2 = 0.0
                u2 = 0.0
                for k in range(3):
                    d = x[j, k] - x[i, k]
                    u = inc[j, k] - inc[i, k]
                    d2 += d * d
                    u2 += u * u
                if d2 > 0.0:
                    g = u2 / d2
                    if not g <= mx:
                        mx = g
        part[c] = mx
    return math.sqrt(chunk_max(part))


@njit(cache=True, parallel=True)
def fire_step(x, v, f, mobile, dt, alpha, ratio, reset):
    """fire_update followed by fire_move with scale 1, in one pass (same operations in the
    same order, so bit-identical to the two calls). Only valid when the caller knows that
    no agent's step dt |v_i| exceeds the cap (see fire.fire_step)."""
    m = f.shape[0]
    b = alpha * ratio
    for i in prange(m):
        for a in range(3):
            if mobile[i, a]:
                va = _fire_velocity(x, v, f, i, a, dt, alpha, b, reset)
                v[i, a] = va
                x[i, a] += dt * va
            else:
                v[i, a] = 0.0
