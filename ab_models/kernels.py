"""Numba kernels of the pair interactions (paper eqs. 1, 2, 4).

Neighbour lists are compressed sparse rows over *both* directions: the entries of agent i
are ``ptr[i]:ptr[i+1]`` of ``nbr`` (neighbour index), ``rest`` (bond rest length in mm, or
0 for a non-bonded entry that only repels) and ``coef_row`` (row of the (P,6) coefficient
table ``coef`` in MPa used by that bond). Each agent sums the forces of its own entries in
their stored order: the result does not depend on the number of threads and no atomics
are used. Every undirected pair is evaluated twice (once from each side).

Sign convention: a scalar pair force F > 0 is attraction; the force on i from j is
F * (x_j - x_i) / d.
"""
import math

import numpy as np
from numba import njit, prange

PI = math.pi


@njit(cache=True)
def hertz_force(d, r1, r2, b):
    """Magnitude (N, > 0 = repulsive) of the Neo-Hookean Hertz contact force (paper eq. 1)
    between spheres of radii r1, r2 (mm) at centre distance d (mm), elastic constant b
    (MPa); zero for d >= r1 + r2."""
    s = r1 + r2
    if d >= s:
        return 0.0
    reff = r1 * r2 / s
    a = math.sqrt(reff * (s - d))
    q = 4.0 * a - 3.0 * PI * reff
    return 8.0 * a ** 3 * b * (16.0 * a * a - 36.0 * PI * a * reff + 27.0 * PI * PI * reff * reff) / (
        3.0 * reff * q * q)


@njit(cache=True)
def bond_force(d, rest, r1, r2, coef, row):
    """Attractive bond force (N, >= 0) of paper eq. 2: (r1 + r2)^2 sum_k c_k s^k with
    s = (d - rest)/rest for d > rest, zero otherwise; c_k = coef[row, k-1] (MPa)."""
    if d <= rest:
        return 0.0
    s = (d - rest) / rest
    p = coef[row, 5]
    for k in range(4, -1, -1):
        p = p * s + coef[row, k]
    return (r1 + r2) * (r1 + r2) * p * s


@njit(cache=True)
def pair_force(d, ri, rj, rest, row, coef, b):
    """Scalar pair force (N, > 0 attraction): bond (if rest > 0) minus Hertz repulsion."""
    f = -hertz_force(d, ri, rj, b)
    if rest > 0.0:
        f += bond_force(d, rest, ri, rj, coef, row)
    return f


@njit(cache=True, parallel=True, fastmath=True)
def forces_csr(pos, rad, ptr, nbr, rest, coef_row, coef, b, contact_rest, out):
    """Total interaction force on every agent, written into ``out`` (M,3) in N.

    pos (M,3) mm, rad (M,) mm; CSR arrays as in the module docstring; ``contact_rest``:
    if True a bonded entry uses rest length r_i + r_j instead of ``rest``. A zero distance
    gives NaN (callers check). Branch-free inner loop (eqs. 1 and 2 evaluated with
    clamped overlap and strain, which give exactly zero outside their ranges)."""
    m = pos.shape[0]
    c27 = 27.0 * PI * PI
    c36 = 36.0 * PI
    c3 = 3.0 * PI
    for i in prange(m):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = rad[i]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            dx = pos[j, 0] - xi
            dy = pos[j, 1] - yi
            dz = pos[j, 2] - zi
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            rj = rad[j]
            s = ri + rj
            # Hertz (eq. 1) with overlap clamped at 0
            ov = max(s - d, 0.0)
            reff = ri * rj / s
            a = math.sqrt(reff * ov)
            q = 4.0 * a - c3 * reff
            fh = 8.0 * a * a * a * b * (16.0 * a * a - c36 * a * reff + c27 * reff * reff) / (3.0 * reff * q * q)
            # bond (eq. 2) with strain clamped at 0; rest <= 0 marks a repulsion-only entry
            l0 = rest[e]
            bonded = l0 > 0.0
            if contact_rest:
                l0 = s
            l0 = l0 if bonded else 1.0
            st = max(d - l0, 0.0) / l0
            row = coef_row[e]
            p = coef[row, 5]
            for k in range(4, -1, -1):
                p = p * st + coef[row, k]
            fb = s * s * p * st if bonded else 0.0
            f = (fb - fh) / d
            fx += f * dx
            fy += f * dy
            fz += f * dz
        out[i, 0] = fx
        out[i, 1] = fy
        out[i, 2] = fz


@njit(cache=True, parallel=True)
def virial_csr(pos, rad, ptr, nbr, rest, coef_row, coef, b, contact_rest, volume, out):
    """Per-agent virial stress (design §3, MPa, tension positive) into ``out`` (M,3,3):
    sigma_i = 1/V_i sum_j F_ij l_ij n_ij n_ij^T, l_ij = r_i + (d_ij - r_i - r_j)/2;
    ``volume`` (M,) mm^3."""
    m = pos.shape[0]
    for i in prange(m):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = rad[i]
        sxx = 0.0
        syy = 0.0
        szz = 0.0
        sxy = 0.0
        sxz = 0.0
        syz = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            dx = pos[j, 0] - xi
            dy = pos[j, 1] - yi
            dz = pos[j, 2] - zi
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            rj = rad[j]
            l0 = rest[e]
            if l0 > 0.0 and contact_rest:
                l0 = ri + rj
            if d >= ri + rj and (l0 <= 0.0 or d <= l0):
                continue
            f = pair_force(d, ri, rj, l0, coef_row[e], coef, b)
            lever = ri + 0.5 * (d - ri - rj)
            w = f * lever / (d * d)
            sxx += w * dx * dx
            syy += w * dy * dy
            szz += w * dz * dz
            sxy += w * dx * dy
            sxz += w * dx * dz
            syz += w * dy * dz
        v = 1.0 / volume[i]
        out[i, 0, 0] = sxx * v
        out[i, 1, 1] = syy * v
        out[i, 2, 2] = szz * v
        out[i, 0, 1] = sxy * v
        out[i, 1, 0] = sxy * v
        out[i, 0, 2] = sxz * v
        out[i, 2, 0] = sxz * v
        out[i, 1, 2] = syz * v
        out[i, 2, 1] = syz * v
