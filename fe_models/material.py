"""Reduced-polynomial hyperelasticity (Abaqus ``*HYPERELASTIC, REDUCED POLYNOMIAL``).

    W = sum_{i=1..N} C_i0 (I1bar - 3)^i + (1/D1) (J - 1)^2,   I1bar = J^(-2/3) tr(F^T F),

N in 1..6 (neo-Hookean: N = 1). Initial shear modulus mu = 2 C10, bulk modulus
kappa = 2 / D1; scenes give the ratio kappa / mu (``bulk_shear_ratio``).

No volumetric locking: the isochoric energy is integrated with the full 2x2x2 Gauss rule,
the volumetric energy with one point at the cell centre (selective reduced integration,
one volume constraint per cell as in the Q1-P0 mixed element / the mean-dilatation
method). For this decoupled W that is the same discrete energy as the F-bar method with
J-bar taken at the centre, since I1bar does not depend on the volumetric part of F.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

from .errors import FEInputError

MAX_TERMS = 6
MODEL = "reduced_polynomial"
DATA_DIR = pathlib.Path(__file__).resolve().parent / "data"


@dataclasses.dataclass(frozen=True)
class ReducedPolynomial:
    """One coefficient set: C_i0 (MPa), i = 1..N, and D1 (1/MPa)."""
    coefficients: tuple
    d1: float
    name: str = "media"

    @property
    def n_terms(self):
        return len(self.coefficients)

    @property
    def shear_modulus(self):
        return 2.0 * self.coefficients[0]

    @property
    def bulk_modulus(self):
        return 2.0 / self.d1

    def summary(self):
        return {"model": MODEL, "n_terms": self.n_terms,
                "C_i0": [float(c) for c in self.coefficients], "D1": float(self.d1),
                "bulk_shear_ratio": self.bulk_modulus / self.shear_modulus}


def validate_coefficients(coefficients, where="material.coefficients_mpa"):
    """Check N in 1..6, finite values, C10 > 0; return a tuple of floats."""
    try:
        c = [float(v) for v in coefficients]
    except (TypeError, ValueError):
        raise FEInputError(f"{where} must be a list of numbers, got {coefficients!r}") from None
    if not 1 <= len(c) <= MAX_TERMS:
        raise FEInputError(f"{where} must hold N = 1..{MAX_TERMS} coefficients C_i0, "
                           f"got N = {len(c)}")
    if not all(math.isfinite(v) for v in c):
        raise FEInputError(f"{where} must be finite, got {c}")
    if not c[0] > 0:
        raise FEInputError(f"{where}: C10 must be positive (initial shear modulus 2 C10), "
                           f"got {c[0]}")
    return tuple(c)


def make_material(coefficients, bulk_shear_ratio=None, d1=None, name="media",
                  where="material"):
    """A validated ReducedPolynomial from C_i0 and either kappa/mu or D1."""
    c = validate_coefficients(coefficients, f"{where}.coefficients_mpa")
    if d1 is None:
        if bulk_shear_ratio is None:
            raise FEInputError(f"{where}: give bulk_shear_ratio or D1")
        try:
            ratio = float(bulk_shear_ratio)
        except (TypeError, ValueError):
            raise FEInputError(f"{where}.bulk_shear_ratio must be a number, "
                               f"got {bulk_shear_ratio!r}") from None
        if not (math.isfinite(ratio) and ratio > 0):
            raise FEInputError(f"{where}.bulk_shear_ratio must be positive and finite, "
                               f"got {bulk_shear_ratio!r}")
        d1 = 2.0 / (ratio * 2.0 * c[0])
    d1 = float(d1)
    if not (math.isfinite(d1) and d1 > 0):
        raise FEInputError(f"{where}: D1 must be positive and finite, got {d1!r}")
    return ReducedPolynomial(coefficients=c, d1=d1, name=name)


def resolve_calibration(name_or_path):
    """Path of a shipped calibration (``fe_models/data/NAME.json``) or of a file."""
    s = str(name_or_path)
    p = pathlib.Path(s)
    if p.suffix == ".json" or p.exists() or "/" in s:
        if not p.is_file():
            raise FEInputError(f"material.calibration file {s!r} does not exist")
        return p
    p = DATA_DIR / f"{s}.json"
    if not p.is_file():
        shipped = sorted(q.stem for q in DATA_DIR.glob("*.json"))
        raise FEInputError(f"material.calibration {s!r} is neither a file nor a shipped "
                           f"calibration ({', '.join(shipped)})")
    return p


def load_calibration(name_or_path):
    """The dict stored in a calibration JSON file (see fe_models.calibration)."""
    p = resolve_calibration(name_or_path)
    try:
        data = json.loads(p.read_text())
        data["coefficients_mpa"] = list(data["coefficients_mpa"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FEInputError(f"material.calibration {str(p)!r} is not a calibration file "
                           f"({type(exc).__name__}: {exc})") from None
    data["path"] = str(p)
    return data


# ---------------------------------------------------------------------------------------
# Plain-NumPy response (used by calibration and tests)

def dW_dI1(coefficients, i1):
    """W'(I1) = sum_i i C_i0 (I1 - 3)^(i-1) for an incompressible deformation."""
    i1 = np.asarray(i1, dtype=float)
    out = np.zeros_like(i1)
    for i, c in enumerate(coefficients, start=1):
        out = out + i * c * (i1 - 3.0) ** (i - 1)
    return out


def uniaxial_cauchy(coefficients, stretch):
    """Cauchy stress (MPa) of incompressible uniaxial tension at ``stretch``."""
    lam = np.asarray(stretch, dtype=float)
    return 2.0 * (lam ** 2 - 1.0 / lam) * dW_dI1(coefficients, lam ** 2 + 2.0 / lam)


def uniaxial_basis(stretch, n_terms):
    """(K, N) matrix A with uniaxial_cauchy(c, stretch) = A @ c (the response is linear)."""
    lam = np.asarray(stretch, dtype=float)
    i1 = lam ** 2 + 2.0 / lam
    return np.stack([2.0 * (lam ** 2 - 1.0 / lam) * i * (i1 - 3.0) ** (i - 1)
                     for i in range(1, n_terms + 1)], axis=1)


# ---------------------------------------------------------------------------------------
# UFL forms (ufl imported here only: the NumPy part above serves the calibration without
# dolfinx)

def kinematics(u):
    import ufl

    d = u.ufl_shape[0]
    F = ufl.variable(ufl.Identity(d) + ufl.grad(u))
    J = ufl.det(F)
    return F, J


def isochoric_energy(F, J, c):
    """sum_i c[i-1] (I1bar - 3)^i with c a UFL vector (Constant of shape (N,))."""
    import ufl

    I1bar = J ** (-2.0 / 3.0) * ufl.tr(F.T * F)
    e = I1bar - 3.0
    n = c.ufl_shape[0]
    W = c[n - 1]
    for i in range(n - 2, -1, -1):            # Horner: e (c1 + e (c2 + ...))
        W = c[i] + e * W
    return e * W


def volumetric_energy(J, d1):
    return (J - 1.0) ** 2 / d1


def cauchy_stress(F, J, c, d1):
    """sigma = J^-1 (dW/dF) F^T (UFL)."""
    import ufl

    W = isochoric_energy(F, J, c) + volumetric_energy(J, d1)
    P = ufl.diff(W, F)
    return P * F.T / J
