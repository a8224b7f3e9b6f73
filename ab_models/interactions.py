"""Public pair-interaction API of design §4b: interaction_forces, virial_stress,
virial_pressure (thin wrappers that build a merged CSR list and call the Numba kernels)."""
import numpy as np

from . import kernels
from .bonds import check_positions, check_radii, overlapping_pairs
from .errors import ABInputError
from .forcefield import validate_coefficients
from .neighbours import pairs_to_csr


def _prepare(positions, radii, bonds, coefficients, B, rest_length):
    p = check_positions(positions)
    m = p.shape[0]
    r = check_radii(radii, m)
    bonds = np.asarray(bonds, np.int64).reshape(-1, 2)
    k = bonds.shape[0]
    if k and (bonds.min() < 0 or bonds.max() >= m or np.any(bonds[:, 0] == bonds[:, 1])):
        raise ABInputError("bonds: indices must be distinct agents in 0..M-1")
    bonds = np.sort(bonds, axis=1)
    if k and len(np.unique(bonds[:, 0] * m + bonds[:, 1])) != k:
        raise ABInputError("bonds: duplicate bonds; pass each pair once")
    c = validate_coefficients(coefficients)
    if c.ndim == 1:
        table, rows = c[None, :], np.zeros(k, np.int64)
    elif c.shape[0] == k:
        table, rows = c, np.arange(k, dtype=np.int64)
    else:
        raise ABInputError(f"coefficients: expected (6,) or per-bond ({k},6), got {c.shape}")
    if not (np.isfinite(B) and B > 0):
        raise ABInputError(f"B must be positive (MPa), got {B!r}")
    if rest_length is None:
        rest = r[bonds[:, 0]] + r[bonds[:, 1]]
    else:
        rest = np.asarray(rest_length, np.float64)
        if rest.shape != (k,) or not (np.all(np.isfinite(rest)) and (k == 0 or rest.min() > 0)):
            raise ABInputError(f"rest_length: expected ({k},) positive lengths in mm or None")
    # non-bonded overlapping pairs: repulsion only (rest 0)
    ov = overlapping_pairs(p, r)
    if len(ov) and k:
        ov = ov[~np.isin(ov[:, 0] * m + ov[:, 1], bonds[:, 0] * m + bonds[:, 1])]
    pairs = np.concatenate([bonds, ov])
    all_rest = np.concatenate([rest, np.zeros(len(ov))])
    all_rows = np.concatenate([rows, np.zeros(len(ov), np.int64)])
    ptr, nbr, (rest2, rows2) = pairs_to_csr(m, pairs, [all_rest, all_rows])
    return p, r, ptr, nbr, np.ascontiguousarray(rest2), np.ascontiguousarray(rows2), np.ascontiguousarray(table)


def interaction_forces(positions, radii, bonds, coefficients, B=0.2, rest_length=None):
    """Force on every agent (M,3) in N: Hertz repulsion (eq. 1) between ALL overlapping
    pairs plus bond forces (eq. 2) of ``bonds`` (K,2).

    coefficients (6,) or per-bond (K,6) MPa (c_k >= 0); B MPa; rest_length None (R_i+R_j)
    or (K,) mm. Convention: scalar pair force > 0 is attraction."""
    p, r, ptr, nbr, rest, rows, table = _prepare(positions, radii, bonds, coefficients, B, rest_length)
    out = np.empty_like(p)
    kernels.forces_csr(p, r, ptr, nbr, rest, rows, table, float(B), False, out)
    return out


def sphere_volume(radii):
    return 4.0 / 3.0 * np.pi * np.asarray(radii, np.float64) ** 3


def _volume(volume, r):
    if volume is None:
        return sphere_volume(r)
    v = np.asarray(volume, np.float64)
    v = np.full(r.shape, float(v)) if v.ndim == 0 else np.ascontiguousarray(v)
    if v.shape != r.shape or not (np.all(np.isfinite(v)) and v.min() > 0):
        raise ABInputError(f"volume: expected a positive scalar or ({r.shape[0]},) mm^3")
    return v


def virial_stress(positions, radii, bonds, coefficients, B=0.2, rest_length=None, volume=None):
    """Per-agent virial stress (M,3,3) in MPa, tension positive (design §3, paper eq. 4
    in tensor form): sigma_i = 1/V_i sum_j F_ij l_ij n_ij n_ij^T over bonds and all
    overlapping pairs, l_ij = R_i + (d_ij - R_i - R_j)/2. volume None: sphere volume
    4/3 pi R_i^3 (paper); a scalar or (M,) mm^3: tissue volume per agent."""
    p, r, ptr, nbr, rest, rows, table = _prepare(positions, radii, bonds, coefficients, B, rest_length)
    vol = _volume(volume, r)
    out = np.empty((p.shape[0], 3, 3))
    kernels.virial_csr(p, r, ptr, nbr, rest, rows, table, float(B), False, vol, out)
    return out


def virial_pressure(stress):
    """Virial pressure (M,) MPa, paper eq. 5: p = -tr(sigma)/3."""
    s = np.asarray(stress, np.float64)
    return -(s[..., 0, 0] + s[..., 1, 1] + s[..., 2, 2]) / 3.0
