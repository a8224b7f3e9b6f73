"""Numba kernels of the pair interactions (paper eqs. 1, 2, 4).

Neighbour lists are compressed sparse rows over *both* directions: the entries of agent i
are ``ptr[i]:ptr[i+1]`` of ``nbr`` (neighbour index), ``rest`` (bond rest length in mm, or
0 for a non-bonded entry that only repels) and ``coef_row`` (row of the (P,6) coefficient
table ``coef`` in MPa used by that bond). Each agent sums the forces of its own entries in
their stored order: the result does not depend on the number of threads and no atomics
are used. Every undirected pair is evaluated twice (once from each side).

Bond compression (``compress``): the paper's eq. 2 acts only in tension; with ``compress``
a bond shorter than its rest length pushes with the odd extension of the same polynomial
(the small-strain behaviour of the paper's pre-tensioned contact network, without its
pre-stress); the Hertz repulsion acts on top once the spheres overlap.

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
def bond_force(d, rest, r1, r2, coef, row, compress=False):
    """Bond force (N, > 0 attraction) of paper eq. 2: (r1 + r2)^2 sum_k c_k s^k with
    s = (d - rest)/rest for d > rest, zero otherwise; c_k = coef[row, k-1] (MPa).
    ``compress``: the bond also resists compression, by the odd extension of the
    polynomial, (r1 + r2)^2 sum_k c_k |s|^(k-1) s (< 0, a push, for d < rest)."""
    if d <= rest and not compress:
        return 0.0
    s = (d - rest) / rest
    sa = abs(s)
    p = coef[row, 5]
    for k in range(4, -1, -1):
        p = p * sa + coef[row, k]
    return (r1 + r2) * (r1 + r2) * p * s


@njit(cache=True)
def pair_force(d, ri, rj, rest, row, coef, b, compress=False):
    """Scalar pair force (N, > 0 attraction): bond (if rest > 0) minus Hertz repulsion."""
    f = -hertz_force(d, ri, rj, b)
    if rest > 0.0:
        f += bond_force(d, rest, ri, rj, coef, row, compress)
    return f


@njit(cache=True, parallel=True, fastmath=True)
def forces_csr(pos, rad, ptr, nbr, rest, coef_row, coef, b, contact_rest, compress, vol, q, ref, out):
    """Total interaction force on every agent, written into ``out`` (M,3) in N.

    pos (M,3) mm, rad (M,) mm; CSR arrays as in the module docstring; ``contact_rest``:
    if True a bonded entry uses rest length r_i + r_j instead of ``rest``; ``compress``: bonds
    also push when shorter than their rest length (see bond_force); ``vol``: every bond
    adds the volumetric force (Q_i + Q_j) D_ij (``ab_models.volumetric``: q (M,10), ref
    (M,3) reference positions, mm).
    A zero distance gives NaN (callers check). Branch-free inner loop (eqs. 1 and 2 evaluated with
    clamped overlap and strain, which give exactly zero outside their ranges)."""
    m = pos.shape[0]
    c27 = 27.0 * PI * PI
    c36 = 36.0 * PI
    c3 = 3.0 * PI
    lo = -1e300 if compress else 0.0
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
            qh = 4.0 * a - c3 * reff
            fh = 8.0 * a * a * a * b * (16.0 * a * a - c36 * a * reff + c27 * reff * reff) / (3.0 * reff * qh * qh)
            # bond (eq. 2) with strain clamped at 0; rest <= 0 marks a repulsion-only entry
            l0 = rest[e]
            bonded = l0 > 0.0
            if contact_rest:
                l0 = s
            l0 = l0 if bonded else 1.0
            st = max(d - l0, lo) / l0
            sa = abs(st)
            row = coef_row[e]
            p = coef[row, 5]
            for k in range(4, -1, -1):
                p = p * sa + coef[row, k]
            fb = s * s * p * st if bonded else 0.0
            f = (fb - fh) / d
            fx += f * dx
            fy += f * dy
            fz += f * dz
            if vol and bonded:
                ex = ref[j, 0] - ref[i, 0]
                ey = ref[j, 1] - ref[i, 1]
                ez = ref[j, 2] - ref[i, 2]
                fx += (q[i, 0] + q[j, 0]) * ex + (q[i, 1] + q[j, 1]) * ey + (q[i, 2] + q[j, 2]) * ez
                fy += (q[i, 3] + q[j, 3]) * ex + (q[i, 4] + q[j, 4]) * ey + (q[i, 5] + q[j, 5]) * ez
                fz += (q[i, 6] + q[j, 6]) * ex + (q[i, 7] + q[j, 7]) * ey + (q[i, 8] + q[j, 8]) * ez
        out[i, 0] = fx
        out[i, 1] = fy
        out[i, 2] = fz


@njit(cache=True, parallel=True)
def virial_csr(pos, rad, ptr, nbr, rest, coef_row, coef, b, contact_rest, compress, vol, q, volume, out):
    """Per-agent virial stress (design §3, MPa, tension positive) into ``out`` (M,3,3):
    sigma_i = 1/V_i sum_j F_ij l_ij n_ij n_ij^T, l_ij = r_i + (d_ij - r_i - r_j)/2;
    ``volume`` (M,) mm^3; ``vol``: plus the volumetric term's hydrostatic stress
    q[i, 9] / V_i (K V ln J_i / V_i, ``ab_models.volumetric``)."""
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
            if d >= ri + rj and (l0 <= 0.0 or (d <= l0 and not compress)):
                continue
            f = pair_force(d, ri, rj, l0, coef_row[e], coef, b, compress)
            lever = ri + 0.5 * (d - ri - rj)
            w = f * lever / (d * d)
            sxx += w * dx * dx
            syy += w * dy * dy
            szz += w * dz * dz
            sxy += w * dx * dy
            sxz += w * dx * dz
            syz += w * dy * dz
        if vol:
            sxx += q[i, 9]
            syy += q[i, 9]
            szz += q[i, 9]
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


# ---------------------------------------------------------------------------------------
# Tissue kernel (used by ab_models.dynamics). Neighbour list from
# neighbours.tissue_neighbour_list: row i = ptr[i]:ptr[i+1] of nbr (int32); its first
# bptr[i+1]-bptr[i] entries are the bonds of i in bond-CSR order (rest length
# brest[bptr[i] + k]), the rest repel only. The coefficient row of a bond is
# layer[i]*n_layers + layer[j] (not stored per entry). Fused with the integrators'
# reductions (chunked, fixed order: independent of the thread count).
#
# fastmath: only flags that keep NaN/inf semantics (NaN from coincident agents must reach
# the integrators' blow-up check): contraction to FMA, reassociation, reciprocal.

NCHUNK = 64
FASTMATH = {"contract", "reassoc", "arcp", "nsz"}
C3PI = 3.0 * PI
C36PI = 36.0 * PI
C27PI2 = 27.0 * PI * PI


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _hertz_over_d(d, s, reff, b):
    """Hertz force (eq. 1, > 0 repulsive) divided by d, for d < s."""
    a = math.sqrt(reff * (s - d))
    q = 4.0 * a - C3PI * reff
    return 8.0 * a * a * a * b * (16.0 * a * a - C36PI * a * reff + C27PI2 * reff * reff) / (3.0 * reff * q * q * d)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _repulsion_row(e_lo, e_hi, xi, yi, zi, ri, pos, rad, nbr, uniform, s0, reff0, b, fx, fy, fz):
    """Hertz repulsion of agent i's non-bonded entries e_lo..e_hi-1 added to (fx, fy, fz)."""
    for e in range(e_lo, e_hi):
        j = nbr[e]
        dx = pos[j, 0] - xi
        dy = pos[j, 1] - yi
        dz = pos[j, 2] - zi
        d2 = dx * dx + dy * dy + dz * dz
        if uniform:
            s = s0
            reff = reff0
        else:
            rj = rad[j]
            s = ri + rj
            reff = ri * rj / s
        if d2 < s * s:
            w = -_hertz_over_d(math.sqrt(d2), s, reff, b)
            fx += w * dx
            fy += w * dy
            fz += w * dz
    return fx, fy, fz


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _volumetric_row(i, e_lo, e_hi, nbr, q, ref, fx, fy, fz):
    """The volumetric term's force on agent i, sum over its bond entries e_lo..e_hi-1 of
    (Q_i + Q_j) D_ij (``ab_models.volumetric``), added to (fx, fy, fz)."""
    q0 = q[i, 0]
    q1 = q[i, 1]
    q2 = q[i, 2]
    q3 = q[i, 3]
    q4 = q[i, 4]
    q5 = q[i, 5]
    q6 = q[i, 6]
    q7 = q[i, 7]
    q8 = q[i, 8]
    xi = ref[i, 0]
    yi = ref[i, 1]
    zi = ref[i, 2]
    for e in range(e_lo, e_hi):
        j = nbr[e]
        ex = ref[j, 0] - xi
        ey = ref[j, 1] - yi
        ez = ref[j, 2] - zi
        fx += (q0 + q[j, 0]) * ex + (q1 + q[j, 1]) * ey + (q2 + q[j, 2]) * ez
        fy += (q3 + q[j, 3]) * ex + (q4 + q[j, 4]) * ey + (q5 + q[j, 5]) * ez
        fz += (q6 + q[j, 6]) * ex + (q7 + q[j, 7]) * ey + (q8 + q[j, 8]) * ez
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
    p_fv = 0.0
    p_ff = 0.0
    p_vv = 0.0
    p_fm = 0.0
    p_dx = 0.0
    p_vm = 0.0
    for i in range(lo, hi):
        p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, out[i, 0], out[i, 1], out[i, 2], pos[i, 0], pos[i, 1],
                                                         pos[i, 2], v, mobile, x0, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
    _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def forces_nl(pos, rad, ptr, nbr, bptr, brest, layer, coef, nlay, b, contact_rest, compress, vol, q, ref,
              uniform, stats, v, mobile, x0, out, part):
    """Forces (N) into out (M,3). If ``stats``: part (NCHUNK,6) per chunk of agents gets
    (sum F.v, sum |F|^2, sum |v|^2, max |F_i|^2 over mobile axes, max |x_i - x0_i|^2,
    max |v_i|^2 over mobile axes). ``vol``: bonds add the volumetric force (Q_i + Q_j) D_ij
    (``ab_models.volumetric``; q (M,10), ref (M,3) reference positions in mm)."""
    m = pos.shape[0]
    size = (m + NCHUNK - 1) // NCHUNK
    r0 = rad[0]
    s0 = 2.0 * r0
    reff0 = 0.5 * r0
    for c in prange(NCHUNK):
        p_fv = 0.0
        p_ff = 0.0
        p_vv = 0.0
        p_fm = 0.0
        p_dx = 0.0
        p_vm = 0.0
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
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if uniform:
                    s = s0
                    reff = reff0
                else:
                    rj = rad[j]
                    s = ri + rj
                    reff = ri * rj / s
                l0 = s if contact_rest else brest[e + boff]
                w = 0.0
                if d < s:
                    w = -_hertz_over_d(d, s, reff, b)
                if d > l0 or compress:
                    row = li + layer[j] if nlay > 1 else 0
                    st = (d - l0) / l0
                    sa = abs(st)
                    p = coef[row, 5]
                    p = p * sa + coef[row, 4]
                    p = p * sa + coef[row, 3]
                    p = p * sa + coef[row, 2]
                    p = p * sa + coef[row, 1]
                    p = p * sa + coef[row, 0]
                    w += s * s * p * st / d
                fx += w * dx
                fy += w * dy
                fz += w * dz
            fx, fy, fz = _repulsion_row(e0 + nb, ptr[i + 1], xi, yi, zi, ri, pos, rad, nbr, uniform, s0, reff0, b,
                                        fx, fy, fz)
            if vol:  # a loop of its own: the bond loop above stays branch-free (vectorised)
                fx, fy, fz = _volumetric_row(i, e0, e0 + nb, nbr, q, ref, fx, fy, fz)
            out[i, 0] = fx
            out[i, 1] = fy
            out[i, 2] = fz
            if stats:
                p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, fx, fy, fz, xi, yi, zi, v, mobile, x0,
                                                                 p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
        if stats:
            _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)


@njit(cache=True, inline="always")
def uniform_pair_constants(rad, coef, b):
    """Constants of the uniform-radius kernels: (s0 = 2 r, effective radius r/2, s0^2,
    Hertz prefactor 8 B / (3 r/2), c_1..c_6 of coefficient row 0), from rad[0] (mm), coef
    (P,6) MPa and B MPa."""
    r0 = rad[0]
    s0 = 2.0 * r0
    reff0 = 0.5 * r0
    return (s0, reff0, s0 * s0, 8.0 * b / (3.0 * reff0), coef[0, 0], coef[0, 1], coef[0, 2], coef[0, 3],
            coef[0, 4], coef[0, 5])


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def forces_nl_fast(pos, rad, ptr, nbr, bptr, brest, layer, coef, nlay, b, contact_rest, compress, vol, q, ref,
                   uniform, stats, v, mobile, x0, out, part):
    """forces_nl for a uniform radius, rest length r_i + r_j and one coefficient set, without
    the volumetric term (the paper's tissue; same arguments, the unused ones ignored: the
    caller routes contact_rest False or vol True elsewhere). The bond loop is
    branch-free (clamped overlap and strain give exactly zero outside their ranges) with
    one division per entry, which lets LLVM vectorise it (AVX2 gathers, 4 entries)."""
    m = pos.shape[0]
    size = (m + NCHUNK - 1) // NCHUNK
    s0, reff0, ss0, kh, c0, c1, c2, c3, c4, c5 = uniform_pair_constants(rad, coef, b)
    lo = -1e300 if compress else 0.0
    for c in prange(NCHUNK):
        p_fv = 0.0
        p_ff = 0.0
        p_vv = 0.0
        p_fm = 0.0
        p_dx = 0.0
        p_vm = 0.0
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
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                a = math.sqrt(reff0 * max(s0 - d, 0.0))
                qh = 4.0 * a - C3PI * reff0
                q2 = qh * qh
                fh = kh * a * a * a * (16.0 * a * a - C36PI * a * reff0 + C27PI2 * reff0 * reff0)
                st = max(d - s0, lo) / s0
                sa = abs(st)
                p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
                w = (ss0 * p * st * q2 - fh) / (q2 * d)
                fx += w * dx
                fy += w * dy
                fz += w * dz
            fx, fy, fz = _repulsion_row(e0 + nb, ptr[i + 1], xi, yi, zi, ri, pos, rad, nbr, uniform, s0, reff0, b,
                                        fx, fy, fz)
            out[i, 0] = fx
            out[i, 1] = fy
            out[i, 2] = fz
            if stats:
                p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, fx, fy, fz, xi, yi, zi, v, mobile, x0,
                                                                 p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
        if stats:
            _store_part(part, c, p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def forces_nl_fast_rest(pos, rad, ptr, nbr, bptr, brest, layer, coef, nlay, b, contact_rest, compress, vol, q,
                        ref, uniform, stats, v, mobile, x0, out, part):
    """forces_nl_fast with each bond's stored rest length brest (rest-length mode "initial",
    the shipped scenes) and the volumetric term if ``vol``. A kernel of its own: one kernel
    for both rest-length modes (a select, or two loops) measured 25-35 % slower in the
    contact mode at 10^6 agents. The bond loop is
    branch-free (clamped overlap and strain give exactly zero outside their ranges) with
    one division per entry, which lets LLVM vectorise it (AVX2 gathers, 4 entries)."""
    m = pos.shape[0]
    size = (m + NCHUNK - 1) // NCHUNK
    s0, reff0, ss0, kh, c0, c1, c2, c3, c4, c5 = uniform_pair_constants(rad, coef, b)
    lo = -1e300 if compress else 0.0
    for c in prange(NCHUNK):
        p_fv = 0.0
        p_ff = 0.0
        p_vv = 0.0
        p_fm = 0.0
        p_dx = 0.0
        p_vm = 0.0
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
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                a = math.sqrt(reff0 * max(s0 - d, 0.0))
                qh = 4.0 * a - C3PI * reff0
                q2 = qh * qh
                fh = kh * a * a * a * (16.0 * a * a - C36PI * a * reff0 + C27PI2 * reff0 * reff0)
                l0 = brest[e + boff]
                st = max(d - l0, lo) / l0
                sa = abs(st)
                p = ((((c5 * sa + c4) * sa + c3) * sa + c2) * sa + c1) * sa + c0
                w = (ss0 * p * st * q2 - fh) / (q2 * d)
                fx += w * dx
                fy += w * dy
                fz += w * dz
            fx, fy, fz = _repulsion_row(e0 + nb, ptr[i + 1], xi, yi, zi, ri, pos, rad, nbr, uniform, s0, reff0, b,
                                        fx, fy, fz)
            if vol:  # a loop of its own: the bond loop above stays branch-free (vectorised)
                fx, fy, fz = _volumetric_row(i, e0, e0 + nb, nbr, q, ref, fx, fy, fz)
            out[i, 0] = fx
            out[i, 1] = fy
            out[i, 2] = fz
            if stats:
                p_fv, p_ff, p_vv, p_fm, p_dx, p_vm = _agent_stats(i, fx, fy, fz, xi, yi, zi, v, mobile, x0,
                                                                 p_fv, p_ff, p_vv, p_fm, p_dx, p_vm)
        if stats:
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


@njit(cache=True, parallel=True)
def virial_nl(pos, rad, ptr, nbr, bptr, brest, layer, coef, nlay, b, contact_rest, compress, vol, q, volume, out):
    """Per-agent virial stress (design §3, MPa) into out (M,3,3) from the tissue
    neighbour list (see forces_nl)."""
    m = pos.shape[0]
    for i in prange(m):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ri = rad[i]
        e0 = ptr[i]
        nb = bptr[i + 1] - bptr[i]
        boff = bptr[i] - e0
        sxx = 0.0
        syy = 0.0
        szz = 0.0
        sxy = 0.0
        sxz = 0.0
        syz = 0.0
        for e in range(e0, ptr[i + 1]):
            j = nbr[e]
            dx = pos[j, 0] - xi
            dy = pos[j, 1] - yi
            dz = pos[j, 2] - zi
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            rj = rad[j]
            l0 = 0.0
            if e < e0 + nb:
                l0 = ri + rj if contact_rest else brest[e + boff]
            if d >= ri + rj and (l0 <= 0.0 or (d <= l0 and not compress)):
                continue
            row = layer[i] * nlay + layer[j] if nlay > 1 else 0
            f = pair_force(d, ri, rj, l0, row, coef, b, compress)
            lever = ri + 0.5 * (d - ri - rj)
            w = f * lever / (d * d)
            sxx += w * dx * dx
            syy += w * dy * dy
            szz += w * dz * dz
            sxy += w * dx * dy
            sxz += w * dx * dz
            syz += w * dy * dz
        if vol:
            sxx += q[i, 9]
            syy += q[i, 9]
            szz += q[i, 9]
        vv = 1.0 / volume[i]
        out[i, 0, 0] = sxx * vv
        out[i, 1, 1] = syy * vv
        out[i, 2, 2] = szz * vv
        out[i, 0, 1] = sxy * vv
        out[i, 1, 0] = sxy * vv
        out[i, 0, 2] = sxz * vv
        out[i, 2, 0] = sxz * vv
        out[i, 1, 2] = syz * vv
        out[i, 2, 1] = syz * vv


@njit(cache=True, fastmath=FASTMATH, inline="always", error_model="numpy")
def _pair_w_fast(d, bonded, s0, ss0, reff0, kh, c0, c1, c2, c3, c4, c5):
    """Scalar force / d of forces_nl_fast (branch-free; the bond term only if ``bonded``)."""
    a = math.sqrt(reff0 * max(s0 - d, 0.0))
    q = 4.0 * a - C3PI * reff0
    q2 = q * q
    fh = kh * a * a * a * (16.0 * a * a - C36PI * a * reff0 + C27PI2 * reff0 * reff0)
    st = max(d - s0, 0.0) / s0
    p = ((((c5 * st + c4) * st + c3) * st + c2) * st + c1) * st + c0
    fb = ss0 * p * st * q2 if bonded else 0.0
    return (fb - fh) / (q2 * d)


@njit(cache=True, parallel=True, fastmath=FASTMATH, error_model="numpy")
def forces_half_fast(pos, rad, hptr, hmid, hnbr, coef, b, stats, v, mobile, x0, out, part):
    """forces_nl_fast (uniform radius, rest length r_i + r_j, one coefficient set) on the
    chunk-split list of neighbours.split_neighbour_list: every pair inside a block of
    agents is evaluated once (+F to i, -F to j, both owned by the block's thread), pairs
    across blocks once from each side. Same arithmetic per pair as forces_nl_fast (float64),
    only the summation order differs; deterministic on any thread count (fixed blocks,
    fixed order, no atomics). ``part`` as in forces_nl. Tension-only bonds
    (bond_compression "none"); measured no faster than forces_nl_fast, so only
    bench_ab and the tests call it."""
    m = pos.shape[0]
    size = (m + NCHUNK - 1) // NCHUNK
    s0, reff0, ss0, kh, c0, c1, c2, c3, c4, c5 = uniform_pair_constants(rad, coef, b)
    for c in prange(NCHUNK):
        lo = c * size
        hi = min(m, (c + 1) * size)
        for i in range(lo, hi):
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
        for i in range(lo, hi):
            xi = pos[i, 0]
            yi = pos[i, 1]
            zi = pos[i, 2]
            fx = 0.0
            fy = 0.0
            fz = 0.0
            # same block, j > i: +F on i, -F on j
            for e in range(hptr[i], hmid[i]):
                jj = hnbr[e]
                bonded = jj >= 0
                j = jj if bonded else ~jj
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                w = _pair_w_fast(d, bonded, s0, ss0, reff0, kh, c0, c1, c2, c3, c4, c5)
                gx = w * dx
                gy = w * dy
                gz = w * dz
                fx += gx
                fy += gy
                fz += gz
                out[j, 0] -= gx
                out[j, 1] -= gy
                out[j, 2] -= gz
            # other blocks: own side only
            for e in range(hmid[i], hptr[i + 1]):
                jj = hnbr[e]
                bonded = jj >= 0
                j = jj if bonded else ~jj
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                w = _pair_w_fast(d, bonded, s0, ss0, reff0, kh, c0, c1, c2, c3, c4, c5)
                fx += w * dx
                fy += w * dy
                fz += w * dz
            out[i, 0] += fx
            out[i, 1] += fy
            out[i, 2] += fz
        if stats:
            _chunk_stats(lo, hi, pos, v, mobile, x0, out, part, c)



