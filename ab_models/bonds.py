"""Bond construction (Numba cell list, neighbours.bond_csr) and input checks shared by the public API."""
import numpy as np
from scipy.spatial import cKDTree

from .errors import ABInputError
from .neighbours import bond_csr, csr_to_pairs


def check_positions(positions, name="positions"):
    """(M,3) float64 C-contiguous array; ABInputError for a wrong shape or NaN/inf."""
    p = np.ascontiguousarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ABInputError(f"{name}: expected shape (M,3) in mm, got {p.shape}")
    if not np.all(np.isfinite(p)):
        bad = int(np.count_nonzero(~np.isfinite(p).all(axis=1)))
        raise ABInputError(f"{name}: {bad} agent position(s) are NaN or infinite; remove or fix them")
    return p


def check_radii(radii, m, name="radii"):
    """(M,) float64 radii (a scalar is broadcast); ABInputError unless finite and > 0."""
    r = np.asarray(radii, dtype=np.float64)
    if r.ndim == 0:
        r = np.full(m, float(r))
    r = np.ascontiguousarray(r)
    if r.shape != (m,):
        raise ABInputError(f"{name}: expected shape ({m},) or a scalar, got {r.shape}")
    if m and not (np.all(np.isfinite(r)) and r.min() > 0):
        raise ABInputError(f"{name}: agent radii must be positive and finite (mm), got min {r.min():g}")
    return r


def build_bonds(positions, radii, cutoff):
    """Bonds between all agent pairs closer than ``cutoff * (R_i + R_j)``.

    positions (M,3) mm, radii (M,) mm (or scalar), cutoff > 0 (dimensionless).
    Returns (K,2) int64 pairs with i < j, sorted lexicographically."""
    p = check_positions(positions)
    r = check_radii(radii, p.shape[0])
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ABInputError(f"build_bonds: cutoff must be positive (multiple of R_i + R_j), got {cutoff!r}")
    if p.shape[0] < 2:
        return np.zeros((0, 2), np.int64)
    ptr, nbr, _, _ = bond_csr(p, r, float(cutoff))  # rows sorted: the pairs come out lexsorted
    return csr_to_pairs(ptr, nbr)


def overlapping_pairs(positions, radii):
    """All pairs (K,2), i < j, with d_ij < R_i + R_j."""
    if positions.shape[0] < 2:
        return np.zeros((0, 2), np.int64)
    tree = cKDTree(positions)
    pairs = tree.query_pairs(2.0 * float(radii.max()), output_type="ndarray").astype(np.int64)
    if len(pairs):
        d = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
        pairs = pairs[d < radii[pairs[:, 0]] + radii[pairs[:, 1]]]
        pairs.sort(axis=1)
    return pairs
