"""Numba kernels of the pair interactions (paper eqs. 1, 2, 4) and the volumetric term.

Where each equation lives (``dynamics`` case = the kernel ``forces.evaluate_forces``
chooses; the NumPy reference is what the tests compare against):

=====================  ==============================  ===========================  ==============================
equation               scalar function (Numba)         kernels using it             NumPy reference
=====================  ==============================  ===========================  ==============================
eq. 1 Hertz repulsion  ``hertz_force`` / ``_hertz``   forces_nl, virial_nl,        ``reference.hertz_force_np``
                                                       forces_csr, virial_csr
eq. 2 bond force       ``bond_force``                  as eq. 1                     ``reference.bond_force_np``
volumetric term        ``_volumetric_pair``            forces_nl, forces_csr        ``volumetric.volumetric_forces_np``
  (``volumetric``)     (its per-agent terms:
                       ``volumetric._terms``)
eq. 4 virial stress    ``_virial_weight``              virial_nl, virial_csr        ``reference.virial_stress_np``
=====================  ==============================  ===========================  ==============================

Dispatch cases: a tissue with one radius and one coefficient set runs the SELL kernels
(``sell.forces_sell``, ``sell.volumetric_terms_sell``: the same formulas written once more
as vector IR in ``sell_ir``, the one vector variant); every other tissue runs
``forces_nl``; the virial stress of a tissue is always ``virial_nl``. ``forces_csr`` and
``virial_csr`` serve the pair-list API (``interactions.interaction_forces``,
``interactions.virial_stress``: explicit bonds with per-bond coefficients).

Pair-list CSR (forces_csr, virial_csr): compressed sparse rows over *both* directions; the
entries of agent i are ``ptr[i]:ptr[i+1]`` of ``nbr`` (neighbour index), ``rest`` (bond
rest length in mm, or 0 for a non-bonded entry that only repels) and ``coef_row`` (row of
the (P,6) coefficient table ``coef`` in MPa used by that bond).

Tissue neighbour list (forces_nl, virial_nl; built by ``neighbours.tissue_neighbour_list``):
row i = ``ptr[i]:ptr[i+1]`` of ``nbr`` (int32); its first ``bptr[i+1] - bptr[i]`` entries
are the bonds of i in bond-CSR order (rest length ``brest[bptr[i] + k]``), the rest repel
only. The coefficient row of a bond is ``layer[i] * n_layers + layer[j]`` (not stored per
entry).

Each agent sums the forces of its own entries in their stored order: the result does not
depend on the number of threads and no atomics are used. Every undirected pair is
evaluated twice (once from each side).

Bond compression (``compress``): the paper's eq. 2 acts only in tension; with ``compress``
a bond shorter than its rest length pushes with the odd extension of the same polynomial
(the small-strain behaviour of the paper's pre-tensioned contact network, without its
pre-stress); the Hertz repulsion acts on top once the spheres overlap.

Sign convention: a scalar pair force F > 0 is attraction; the force on i from j is
F * (x_j - x_i) / d.

fastmath: only flags that keep NaN/inf semantics (NaN from coincident agents must reach
the integrators' blow-up check): contraction to FMA, reassociation, reciprocal, no signed
zeros (``FASTMATH``).
"""
import math

import numpy as np
from numba import njit, prange

PI = math.pi
NCHUNK = 64  # fixed chunks of agents for the integrators' sums (independent of the thread count)
FASTMATH = {"contract", "reassoc", "arcp", "nsz"}
C3PI = 3.0 * PI
C36PI = 36.0 * PI
C27PI2 = 27.0 * PI * PI


@njit(cache=True, inline="always")
def _hertz(d, s, reff, b):
    """Paper eq. 1: Hertz repulsion magnitude (N, > 0 repulsive) at centre distance d < s
    (mm), s = r_i + r_j, effective radius reff = r_i r_j / s (mm), elastic constant b (MPa)."""
    a = math.sqrt(reff * (s - d))
    q = 4.0 * a - C3PI * reff
    return 8.0 * a ** 3 * b * (16.0 * a * a - C36PI * a * reff + C27PI2 * reff * reff) / (3.0 * reff * q * q)


@njit(cache=True)
def hertz_force(d, r1, r2, b):
    """Paper eq. 1 for spheres of radii r1, r2 (mm) at distance d (mm): N, > 0 repulsive,
    zero for d >= r1 + r2; b MPa."""
    s = r1 + r2
    if d >= s:
        return 0.0
    return _hertz(d, s, r1 * r2 / s, b)


@njit(cache=True, inline="always")
def bond_force(d, rest, s, coef, row, compress=False):
    """Paper eq. 2: bond force (N, > 0 attraction) s^2 sum_k c_k x^k with strain
    x = (d - rest)/rest for d > rest (d, rest mm; s = r_i + r_j mm), zero otherwise;
    c_k = coef[row, k-1] (MPa). ``compress``: the bond also resists compression, by the odd
    extension of the polynomial, s^2 sum_k c_k |x|^(k-1) x (< 0, a push, for d < rest)."""
    if d <= rest and not compress:
        return 0.0
    x = (d - rest) / rest
    xa = abs(x)
    p = coef[row, 5]
    for k in range(4, -1, -1):
        p = p * xa + coef[row, k]
    return s * s * p * x


@njit(cache=True, inline="always")
def pair_force(d, ri, rj, rest, row, coef, b, compress=False):
    """Scalar pair force (N, > 0 attraction): bond (if rest > 0) minus Hertz repulsion."""
    f = -hertz_force(d, ri, rj, b)
    if rest > 0.0:
        f += bond_force(d, rest, ri + rj, coef, row, compress)
    return f


@njit(cache=True, inline="always")
def _separation(pos, j, xi, yi, zi):
    """(x_j - x_i components, |x_j - x_i|) in mm, for agent i at (xi, yi, zi)."""
    dx = pos[j, 0] - xi
    dy = pos[j, 1] - yi
    dz = pos[j, 2] - zi
    return dx, dy, dz, math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always")
def _volumetric_pair(q, i, j, ex, ey, ez):
    """The volumetric term's force (N) on agent i from its bond to j: (Q_i + Q_j) D_ij with
    D_ij = (ex, ey, ez) the bond in the reference configuration (mm) and q (M,10) the
    per-agent terms of ``volumetric.agent_terms``."""
    gx = (q[i, 0] + q[j, 0]) * ex + (q[i, 1] + q[j, 1]) * ey + (q[i, 2] + q[j, 2]) * ez
    gy = (q[i, 3] + q[j, 3]) * ex + (q[i, 4] + q[j, 4]) * ey + (q[i, 5] + q[j, 5]) * ez
    gz = (q[i, 6] + q[j, 6]) * ex + (q[i, 7] + q[j, 7]) * ey + (q[i, 8] + q[j, 8]) * ez
    return gx, gy, gz


@njit(cache=True, inline="always")
def _virial_weight(d, ri, rj, l0, row, coef, b, compress):
    """F_ij l_ij / d^2 of paper eq. 4 (N/mm; l_ij = r_i + (d - r_i - r_j)/2 the lever arm),
    so that the pair adds w (x_j - x_i)(x_j - x_i)^T to agent i's virial sum; l0 <= 0 marks
    a repulsion-only entry."""
    f = pair_force(d, ri, rj, l0, row, coef, b, compress)
    lever = ri + 0.5 * (d - ri - rj)
    return f * lever / (d * d)


@njit(cache=True, inline="always")
def _virial_add(w, dx, dy, dz, sxx, syy, szz, sxy, sxz, syz):
    """The six virial sums plus w (dx, dy, dz)(dx, dy, dz)^T."""
    return (sxx + w * dx * dx, syy + w * dy * dy, szz + w * dz * dz, sxy + w * dx * dy, sxz + w * dx * dz,
            syz + w * dy * dz)


@njit(cache=True, inline="always")
def _store_virial(out, i, sxx, syy, szz, sxy, sxz, syz, vol, diag, volume):
    """out[i] (3,3) = (the six sums, plus diag on the diagonal if ``vol``) / volume (mm^3): MPa."""
    if vol:
        sxx += diag
        syy += diag
        szz += diag
    v = 1.0 / volume
    out[i, 0, 0] = sxx * v
    out[i, 1, 1] = syy * v
    out[i, 2, 2] = szz * v
    out[i, 0, 1] = sxy * v
    out[i, 1, 0] = sxy * v
    out[i, 0, 2] = sxz * v
    out[i, 2, 0] = sxz * v
    out[i, 1, 2] = syz * v
    out[i, 2, 1] = syz * v


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def forces_csr(pos, rad, ptr, nbr, rest, coef_row, coef, b, compress, vol, q, ref, out):
    """Total interaction force on every agent of a pair-list CSR (module docstring), into
    ``out`` (M,3) in N. pos (M,3) mm, rad (M,) mm; ``compress``: bonds also push when
    shorter than their rest length (see bond_force); ``vol``: every bond adds the
    volumetric force (q (M,10), ref (M,3) reference positions, mm). A zero distance gives
    NaN (the callers check)."""
    m = pos.shape[0]
    for i in prange(m):
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            dx, dy, dz, d = _separation(pos, j, pos[i, 0], pos[i, 1], pos[i, 2])
            w = pair_force(d, rad[i], rad[j], rest[e], coef_row[e], coef, b, compress) / d
            fx += w * dx
            fy += w * dy
            fz += w * dz
            if vol and rest[e] > 0.0:
                gx, gy, gz = _volumetric_pair(q, i, j, ref[j, 0] - ref[i, 0], ref[j, 1] - ref[i, 1],
                                              ref[j, 2] - ref[i, 2])
                fx += gx
                fy += gy
                fz += gz
        out[i, 0] = fx
        out[i, 1] = fy
        out[i, 2] = fz


@njit(cache=True, parallel=True)
def virial_csr(pos, rad, ptr, nbr, rest, coef_row, coef, b, compress, vol, q, volume, out):
    """Per-agent virial stress (paper eq. 4 in tensor form, MPa, tension positive) of a
    pair-list CSR into ``out`` (M,3,3): sigma_i = 1/V_i sum_j F_ij l_ij n_ij n_ij^T,
    l_ij = r_i + (d_ij - r_i - r_j)/2; ``volume`` (M,) mm^3; ``vol``: plus the volumetric
    term's hydrostatic stress q[i, 9] / V_i (``ab_models.volumetric``)."""
    m = pos.shape[0]
    for i in prange(m):
        ri = rad[i]
        sxx = syy = szz = sxy = sxz = syz = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            dx, dy, dz, d = _separation(pos, j, pos[i, 0], pos[i, 1], pos[i, 2])
            rj = rad[j]
            l0 = rest[e]
            if d >= ri + rj and (l0 <= 0.0 or (d <= l0 and not compress)):
                continue
            w = _virial_weight(d, ri, rj, l0, coef_row[e], coef, b, compress)
            sxx, syy, szz, sxy, sxz, syz = _virial_add(w, dx, dy, dz, sxx, syy, szz, sxy, sxz, syz)
        _store_virial(out, i, sxx, syy, szz, sxy, sxz, syz, vol, q[i, 9] if vol else 0.0, volume[i])


# ---------------------------------------------------------------------------------------
# Tissue kernels (the general dispatch case of ``forces.evaluate_forces``), fused with the
# integrators' reductions (chunked, fixed order: independent of the thread count).

@njit(cache=True, inline="always")
def _contact(uniform, s0, reff0, ri, rj):
    """(r_i + r_j, effective radius r_i r_j / (r_i + r_j)) in mm: (s0, reff0) if ``uniform``."""
    if uniform:
        return s0, reff0
    s = ri + rj
    return s, ri * rj / s


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _repulsion_row(e_lo, e_hi, xi, yi, zi, ri, pos, rad, nbr, uniform, s0, reff0, b, fx, fy, fz):
    """Hertz repulsion of agent i's non-bonded entries e_lo..e_hi-1 added to (fx, fy, fz)."""
    for e in range(e_lo, e_hi):
        j = nbr[e]
        dx = pos[j, 0] - xi
        dy = pos[j, 1] - yi
        dz = pos[j, 2] - zi
        d2 = dx * dx + dy * dy + dz * dz
        s, reff = _contact(uniform, s0, reff0, ri, rad[j])
        if d2 < s * s:
            d = math.sqrt(d2)
            w = -_hertz(d, s, reff, b) / d
            fx += w * dx
            fy += w * dy
            fz += w * dz
    return fx, fy, fz


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _volumetric_row(i, e_lo, e_hi, nbr, q, ref, fx, fy, fz):
    """The volumetric term's force on agent i summed over its bond entries e_lo..e_hi-1,
    added to (fx, fy, fz)."""
    for e in range(e_lo, e_hi):
        j = nbr[e]
        gx, gy, gz = _volumetric_pair(q, i, j, ref[j, 0] - ref[i, 0], ref[j, 1] - ref[i, 1], ref[j, 2] - ref[i, 2])
        fx += gx
        fy += gy
        fz += gz
    return fx, fy, fz


@njit(cache=True, inline="always")
def _agent_stats(i, fx, fy, fz, xi, yi, zi, v, mobile, x0, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm):
    """Agent i's share of the integrators' sums: (sum F.v, sum |F|^2, sum |v|^2, max |F_i|^2,
    max |x_i - x0_i|^2, max |v_i|^2) over mobile axes, updated from the running values
    (the maxima propagate NaN)."""
    fi = 0.0
    if mobile[i, 0]:
        p_fv += fx * v[i, 0]
        p_vv += v[i, 0] * v[i, 0]
        fi += fx * fx
    if mobile[i, 1]:
        p_fv += fy * v[i, 1]
        p_vv += v[i, 1] * v[i, 1]
        fi += fy * fy
    if mobile[i, 2]:
        p_fv += fz * v[i, 2]
        p_vv += v[i, 2] * v[i, 2]
        fi += fz * fz
    p_ff += fi
    if not fi <= p_fm:
        p_fm = fi
    vi = 0.0
    for a in range(3):
        if mobile[i, a]:
            vi += v[i, a] * v[i, a]
    if not vi <= p_vm:
        p_vm = vi
    ux = xi - x0[i, 0]
    uy = yi - x0[i, 1]
    uz = zi - x0[i, 2]
    u2 = ux * ux + uy * uy + uz * uz
    if not u2 <= p_dx:
        p_dx = u2
    return p_fv, p_ff, p_vv, p_fm, p_dx, p_vm


@njit(cache=True, inline="always")
def _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm):
    """Chunk c's integrator sums (see _agent_stats) into part[c]."""
    part[c, 0] = p_fv
    part[c, 1] = p_ff
    part[c, 2] = p_vv
    part[c, 3] = p_fm
    part[c, 4] = p_dx
    part[c, 5] = p_vm


@njit(cache=True, inline="always")
def _chunk_stats(lo, hi, pos, v, mobile, x0, out, part, c):
    """The sums of _agent_stats over agents lo..hi-1 (forces read back from ``out``) into part[c]."""
    p_fv = p_ff = p_vv = p_fm = p_dx = p_vm = 0.0
    for i in range(lo, hi):
        p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, out[i, 0], out[i, 1], out[i, 2], pos[i, 0], pos[i, 1],
                                                         pos[i, 2], v, mobile, x0, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
    _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)


@njit(cache=True)
def reduce_parts(part):
    """Combine the (NCHUNK,6) chunk results of forces_nl in a fixed order."""
    out = np.zeros(6)
    for c in range(part.shape[0]):
        out[0] += part[c, 0]
        out[1] += part[c, 1]
        out[2] += part[c, 2]
        if not part[c, 3] <= out[3]:
            out[3] = part[c, 3]
        if not part[c, 4] <= out[4]:
            out[4] = part[c, 4]
        if not part[c, 5] <= out[5]:
            out[5] = part[c, 5]
    return out


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def forces_nl(pos, rad, ptr, nbr, bptr, brest, layer, coef, nlay, b, contact_rest, compress, vol, q, ref,
              uniform, stats, v, mobile, x0, out, part):
    """Forces (N) on every agent of a tissue neighbour list (module docstring) into out (M,3).

    pos (M,3) mm, rad (M,) mm; bptr (M+1,), brest (2K,) mm the tissue's bond CSR and rest
    lengths; layer (M,) int8 and coef (nlay^2, 6) MPa the coefficient table
    (``ForceField.pair_table``); b MPa; ``contact_rest``: rest length r_i + r_j instead of
    brest; ``compress``: bonds push when shorter than their rest length; ``vol``: bonds add
    the volumetric force (q (M,10), ref (M,3) reference positions in mm); ``uniform``: all
    radii equal rad[0]. If ``stats``: part (NCHUNK,6) gets each chunk's integrator sums
    (``_agent_stats``; v (M,3) velocities, mobile (M,3) bool, x0 (M,3) the list's build
    positions)."""
    m = pos.shape[0]
    size = (m + NCHUNK - 1) // NCHUNK
    r0 = rad[0]
    s0 = 2.0 * r0
    reff0 = 0.5 * r0
    for c in prange(NCHUNK):
        p_fv = p_ff = p_vv = p_fm = p_dx = p_vm = 0.0
        for i in range(c * size, min(m, (c + 1) * size)):
            xi = pos[i, 0]
            yi = pos[i, 1]
            zi = pos[i, 2]
            ri = rad[i]
            li = layer[i] * nlay
            e0 = ptr[i]
            nb = bptr[i + 1] - bptr[i]
            boff = bptr[i] - e0
            fx = 0.0
            fy = 0.0
            fz = 0.0
            for e in range(e0, e0 + nb):
                j = nbr[e]
                dx, dy, dz, d = _separation(pos, j, xi, yi, zi)
                s, reff = _contact(uniform, s0, reff0, ri, rad[j])
                l0 = s if contact_rest else brest[e + boff]
                w = 0.0
                if d < s:
                    w = -_hertz(d, s, reff, b) / d
                if d > l0 or compress:
                    row = li + layer[j] if nlay > 1 else 0
                    w += bond_force(d, l0, s, coef, row, compress) / d
                fx += w * dx
                fy += w * dy
                fz += w * dz
            fx, fy, fz = _repulsion_row(e0 + nb, ptr[i + 1], xi, yi, zi, ri, pos, rad, nbr, uniform, s0, reff0, b,
                                        fx, fy, fz)
            if vol:  # a loop of its own: the bond loop above stays free of it
                fx, fy, fz = _volumetric_row(i, e0, e0 + nb, nbr, q, ref, fx, fy, fz)
            out[i, 0] = fx
            out[i, 1] = fy
            out[i, 2] = fz
            if stats:
                p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, fx, fy, fz, xi, yi, zi, v, mobile, x0,
                                                                 p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
        if stats:
            _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)


@njit(cache=True, parallel=True)
def virial_nl(pos, rad, ptr, nbr, bptr, brest, layer, coef, nlay, b, contact_rest, compress, vol, q, volume, out):
    """Per-agent virial stress (paper eq. 4 in tensor form, MPa, tension positive) into out
    (M,3,3) from a tissue neighbour list; arguments as forces_nl, volume (M,) mm^3."""
    m = pos.shape[0]
    for i in prange(m):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = rad[i]
        e0 = ptr[i]
        nb = bptr[i + 1] - bptr[i]
        boff = bptr[i] - e0
        sxx = syy = szz = sxy = sxz = syz = 0.0
        for e in range(e0, ptr[i + 1]):
            j = nbr[e]
            dx, dy, dz, d = _separation(pos, j, xi, yi, zi)
            rj = rad[j]
            l0 = 0.0
            if e < e0 + nb:
                l0 = ri + rj if contact_rest else brest[e + boff]
            if d >= ri + rj and (l0 <= 0.0 or (d <= l0 and not compress)):
                continue
            row = layer[i] * nlay + layer[j] if nlay > 1 else 0
            w = _virial_weight(d, ri, rj, l0, row, coef, b, compress)
            sxx, syy, szz, sxy, sxz, syz = _virial_add(w, dx, dy, dz, sxx, syy, szz, sxy, sxz, syz)
        _store_virial(out, i, sxx, syy, szz, sxy, sxz, syz, vol, q[i, 9] if vol else 0.0, volume[i])
