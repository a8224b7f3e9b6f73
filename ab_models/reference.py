"""Plain-NumPy references of the pair interactions, for tests (O(M^2) pair search).

Independent of the Numba kernels and of cKDTree: vectorised over an explicit pair list,
accumulated with ``np.add.at``.
"""
import numpy as np

from .volumetric import volumetric_energy_np, volumetric_forces_np, volumetric_pressure_terms_np


def hertz_force_np(d, r1, r2, b):
    """Vectorised paper eq. 1 (N, > 0 repulsive); zero where d >= r1 + r2."""
    d, r1, r2 = np.broadcast_arrays(np.asarray(d, float), np.asarray(r1, float), np.asarray(r2, float))
    s = r1 + r2
    reff = r1 * r2 / s
    a = np.sqrt(np.clip(reff * (s - d), 0.0, None))
    f = 8 * a ** 3 * b * (16 * a ** 2 - 36 * np.pi * a * reff + 27 * np.pi ** 2 * reff ** 2) / (
        3 * reff * (4 * a - 3 * np.pi * reff) ** 2)
    return np.where(d < s, f, 0.0)


def bond_force_np(d, rest, r1, r2, coef, compress=False):
    """Vectorised paper eq. 2 (N, >= 0); coef (K,6) or (6,) MPa. compress: odd extension
    sum_k c_k |s|^(k-1) s for d < rest as well (a push, < 0)."""
    coef = np.broadcast_to(np.asarray(coef, float), (np.size(d), 6))
    s = (d - rest) / rest
    if not compress:
        s = np.clip(s, 0.0, None)
    poly = sum(coef[:, k] * np.sign(s) * np.abs(s) ** (k + 1) for k in range(6))
    return (r1 + r2) ** 2 * poly


def hertz_energy_np(d, r1, r2, b, n=48):
    """Pair energy (N mm) of the Hertz force, int_d^{r1+r2} F(s) ds, by Gauss-Legendre
    quadrature after s = r1 + r2 - u^2 (smooth integrand)."""
    x, w = np.polynomial.legendre.leggauss(n)
    out = np.zeros(np.size(d))
    d = np.atleast_1d(d).astype(float)
    r1 = np.broadcast_to(r1, d.shape)
    r2 = np.broadcast_to(r2, d.shape)
    for k in range(d.size):
        s = r1[k] + r2[k]
        if d[k] >= s:
            continue
        umax = np.sqrt(s - d[k])
        u = 0.5 * umax * (x + 1)
        out[k] = 0.5 * umax * np.sum(w * hertz_force_np(s - u * u, r1[k], r2[k], b) * 2 * u)
    return out


def bond_energy_np(d, rest, r1, r2, coef, compress=False):
    """Pair energy (N mm) of the bond force: (r1+r2)^2 rest sum_k c_k |s|^(k+1)/(k+1)
    (s clipped at 0 unless compress)."""
    coef = np.broadcast_to(np.asarray(coef, float), (np.size(d), 6))
    s = (d - rest) / rest
    if not compress:
        s = np.clip(s, 0.0, None)
    s = np.abs(s)
    return (r1 + r2) ** 2 * rest * sum(coef[:, k] * s ** (k + 2) / (k + 2) for k in range(6))


def all_overlaps_np(pos, rad):
    """All pairs i < j with d < r_i + r_j by brute force."""
    i, j = np.triu_indices(pos.shape[0], 1)
    d = np.linalg.norm(pos[j] - pos[i], axis=1)
    keep = d < rad[i] + rad[j]
    return np.stack([i[keep], j[keep]], axis=1)


def _pair_terms(pos, rad, bonds, coefficients, b, rest_length):
    bonds = np.asarray(bonds, np.int64).reshape(-1, 2)
    coef = np.asarray(coefficients, float)
    rest = rad[bonds[:, 0]] + rad[bonds[:, 1]] if rest_length is None else np.asarray(rest_length, float)
    ov = all_overlaps_np(pos, rad)
    return bonds, coef, rest, ov


def _pair_forces_np(pos, rad, bonds, coefficients, b, rest_length, compress):
    """(i, j, x_j - x_i, d, scalar force) for the bonds (eq. 2), then for all overlapping
    pairs (eq. 1, negative: repulsion)."""
    bonds, coef, rest, ov = _pair_terms(pos, rad, bonds, coefficients, b, rest_length)
    for pairs, bonded in ((bonds, True), (ov, False)):
        i, j = pairs[:, 0], pairs[:, 1]
        vec = pos[j] - pos[i]
        d = np.linalg.norm(vec, axis=1)
        f = bond_force_np(d, rest, rad[i], rad[j], coef, compress) if bonded else -hertz_force_np(d, rad[i], rad[j], b)
        yield i, j, vec, d, f


def interaction_forces_np(pos, rad, bonds, coefficients, b=0.2, rest_length=None, compress=False,
                          volume_modulus=0.0, agent_volume=None, reference_positions=None):
    """Reference of ab_models.interaction_forces (M,3) N."""
    out = np.zeros_like(pos)
    for i, j, vec, d, f in _pair_forces_np(pos, rad, bonds, coefficients, b, rest_length, compress):
        fv = (f / d)[:, None] * vec
        np.add.at(out, i, fv)
        np.add.at(out, j, -fv)
    if volume_modulus:
        out += volumetric_forces_np(pos, reference_positions, bonds, volume_modulus, agent_volume)
    return out


def total_energy_np(pos, rad, bonds, coefficients, b=0.2, rest_length=None, compress=False,
                    volume_modulus=0.0, agent_volume=None, reference_positions=None):
    """Total energy (N mm) of a configuration: bonds plus all overlapping pairs, plus the
    volumetric term of ab_models.volumetric if volume_modulus > 0."""
    bonds, coef, rest, ov = _pair_terms(pos, rad, bonds, coefficients, b, rest_length)
    ev = 0.0
    if volume_modulus:
        ev = volumetric_energy_np(pos, reference_positions, bonds, volume_modulus, agent_volume)
    db = np.linalg.norm(pos[bonds[:, 1]] - pos[bonds[:, 0]], axis=1)
    do = np.linalg.norm(pos[ov[:, 1]] - pos[ov[:, 0]], axis=1)
    return float(np.sum(bond_energy_np(db, rest, rad[bonds[:, 0]], rad[bonds[:, 1]], coef, compress))
                 + np.sum(hertz_energy_np(do, rad[ov[:, 0]], rad[ov[:, 1]], b)) + ev)


def virial_stress_np(pos, rad, bonds, coefficients, b=0.2, rest_length=None, volume=None, compress=False,
                     volume_modulus=0.0, agent_volume=None, reference_positions=None):
    """Reference of ab_models.virial_stress (M,3,3) MPa."""
    out = np.zeros((pos.shape[0], 3, 3))
    vol = 4.0 / 3.0 * np.pi * rad ** 3 if volume is None else np.broadcast_to(np.asarray(volume, float), rad.shape)
    for i, j, vec, d, f in _pair_forces_np(pos, rad, bonds, coefficients, b, rest_length, compress):
        nn = np.einsum("ka,kb->kab", vec, vec) / (d * d)[:, None, None]
        li = rad[i] + 0.5 * (d - rad[i] - rad[j])
        lj = rad[j] + 0.5 * (d - rad[i] - rad[j])
        np.add.at(out, i, (f * li)[:, None, None] * nn)
        np.add.at(out, j, (f * lj)[:, None, None] * nn)
    if volume_modulus:
        out += volumetric_pressure_terms_np(pos, reference_positions, bonds, volume_modulus,
                                            agent_volume)[:, None, None] * np.eye(3)
    return out / vol[:, None, None]
