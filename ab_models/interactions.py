"""Public pair-interaction API on explicit bond lists: interaction_forces, virial_stress,
virial_pressure (thin wrappers that build a pair-list CSR and call ``kernels.forces_csr`` /
``kernels.virial_csr``)."""
import numpy as np

from . import kernels, volumetric
from .bonds import check_positions, check_radii, overlapping_pairs
from .errors import ABInputError
from .forcefield import COMPRESSION_MODES, ForceField, validate_coefficients
from .neighbours import pairs_to_csr

#: Largest radius ratio R1/R2 for which paper eq. 1 is defined at every overlap: the
#: formula has a pole at a = 3 pi R / 4 (R = R1 R2 / (R1 + R2)); a <= sqrt(R1 R2) (d = 0),
#: and sqrt(R1 R2) < 3 pi R / 4  <=>  R1/R2 < t^2 with t + 1/t = 3 pi / 4, t^2 = 3.2435.
HERTZ_RATIO_MAX = ((3 * np.pi / 8) + np.sqrt((3 * np.pi / 8) ** 2 - 1)) ** 2


def check_pair_geometry(p, r, pairs):
    """ABInputError for coincident agents (d = 0: no direction for the pair force) and for
    overlaps beyond the range of paper eq. 1 (contact radius a >= 3 pi R / 4, where the
    formula has its pole; reachable only for radius ratios > HERTZ_RATIO_MAX)."""
    if len(pairs) == 0:
        return
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(p[j] - p[i], axis=1)
    zero = np.flatnonzero(d == 0)
    if len(zero):
        k = zero[:5]
        raise ABInputError(f"coincident agents (zero distance): {len(zero)} pair(s), e.g. "
                           + ", ".join(f"{a} and {b}" for a, b in zip(i[k], j[k]))
                           + "; remove the duplicates")
    s = r[i] + r[j]
    reff = r[i] * r[j] / s
    a = np.sqrt(reff * np.clip(s - d, 0, None))
    bad = np.flatnonzero(a >= 0.75 * np.pi * reff)
    if len(bad):
        k = bad[0]
        raise ABInputError(f"overlap of agents {i[k]} and {j[k]} (radius ratio {max(r[i[k]], r[j[k]]) / min(r[i[k]], r[j[k]]):.3g}, "
                           f"d = {d[k]:.3g} mm) reaches the pole of the Hertz formula (eq. 1, a = 3 pi R / 4), "
                           f"possible only for radius ratios > {HERTZ_RATIO_MAX:.4f}; use radius ratios <= 3.24 "
                           "or smaller overlaps")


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
    check_pair_geometry(p, r, pairs)
    all_rest = np.concatenate([rest, np.zeros(len(ov))])
    all_rows = np.concatenate([rows, np.zeros(len(ov), np.int64)])
    ptr, nbr, (rest2, rows2) = pairs_to_csr(m, pairs, [all_rest, all_rows])
    return (p, r, ptr, nbr, np.ascontiguousarray(rest2), np.ascontiguousarray(rows2), np.ascontiguousarray(table),
            bonds)


def _volumetric_terms(p, bonds, reference, volume_modulus, agent_volume):
    """(flag, q (M,10), reference (M,3)) of the volumetric term (``ab_models.volumetric``)."""
    f = ForceField(np.zeros(6), volume_modulus=volume_modulus, agent_volume=agent_volume)  # validates
    if not f.volumetric:
        return False, np.zeros((1, 10)), p
    if reference is None:
        raise ABInputError("volume_modulus > 0 needs reference_positions (M,3), the positions the "
                           "local deformation gradients are measured from")
    x0 = check_positions(reference)
    if x0.shape != p.shape:
        raise ABInputError(f"reference_positions: expected shape {p.shape}, got {x0.shape}")
    bptr, bnbr, _ = pairs_to_csr(p.shape[0], bonds, [])
    return True, volumetric.agent_terms(p, x0, bptr, bnbr, f.volume_modulus, f.agent_volume), x0


def _compress_flag(bond_compression):
    if bond_compression not in COMPRESSION_MODES:
        raise ABInputError(f"bond_compression must be one of {COMPRESSION_MODES}, got {bond_compression!r}")
    return bond_compression == "odd"


def interaction_forces(positions, radii, bonds, coefficients, B=0.2, rest_length=None, bond_compression="none",
                       volume_modulus=0.0, agent_volume=None, reference_positions=None):
    """Force on every agent (M,3) in N: Hertz repulsion (eq. 1) between ALL overlapping
    pairs plus bond forces (eq. 2) of ``bonds`` (K,2).

    coefficients (6,) or per-bond (K,6) MPa (c_k >= 0); B MPa; rest_length None (R_i+R_j)
    or (K,) mm; bond_compression "none" (paper: tension only) or "odd" (bonds also push when
    shorter than their rest length, see ForceField); volume_modulus K MPa, agent_volume
    V mm^3 and reference_positions (M,3) mm: the optional volumetric many-body term of
    ``ab_models.volumetric`` over the bonds. Convention: scalar pair force > 0 is
    attraction."""
    compress = _compress_flag(bond_compression)
    p, r, ptr, nbr, rest, rows, table, bonds = _prepare(positions, radii, bonds, coefficients, B, rest_length)
    vol, q, x0 = _volumetric_terms(p, bonds, reference_positions, volume_modulus, agent_volume)
    out = np.empty_like(p)
    kernels.forces_csr(p, r, ptr, nbr, rest, rows, table, float(B), compress, vol, q, x0, out)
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


def virial_stress(positions, radii, bonds, coefficients, B=0.2, rest_length=None, volume=None,
                  bond_compression="none", volume_modulus=0.0, agent_volume=None, reference_positions=None):
    """Per-agent virial stress (M,3,3) in MPa, tension positive (paper eq. 4 in tensor
    form): sigma_i = 1/V_i sum_j F_ij l_ij n_ij n_ij^T over bonds and all
    overlapping pairs, l_ij = R_i + (d_ij - R_i - R_j)/2. volume None: sphere volume
    4/3 pi R_i^3 (paper); a scalar or (M,) mm^3: tissue volume per agent. bond_compression,
    volume_modulus, agent_volume and reference_positions as in interaction_forces (the
    term adds K V (J_i - 1) J_i / V_i on the diagonal)."""
    compress = _compress_flag(bond_compression)
    p, r, ptr, nbr, rest, rows, table, bonds = _prepare(positions, radii, bonds, coefficients, B, rest_length)
    vflag, q, _ = _volumetric_terms(p, bonds, reference_positions, volume_modulus, agent_volume)
    vol = _volume(volume, r)
    out = np.empty((p.shape[0], 3, 3))
    kernels.virial_csr(p, r, ptr, nbr, rest, rows, table, float(B), compress, vflag, q, vol, out)
    return out


def virial_pressure(stress):
    """Virial pressure (M,) MPa, paper eq. 5: p = -tr(sigma)/3."""
    s = np.asarray(stress, np.float64)
    return -(s[..., 0, 0] + s[..., 1, 1] + s[..., 2, 2]) / 3.0
