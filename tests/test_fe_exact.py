"""The semi-analytic thick-walled tube (fe_models.exact): closed forms and identities."""

import math

import numpy as np
import pytest

from fe_models import exact
from fe_models import tube_inflation_exact

RI, RO, P = 1.26, 2.32, 0.013332
SIX = [0.01, 0.05, 0.3, 1.0, 3.0, 6.0]


def neo_hookean_plane_strain_pressure(c10, ri):
    """Closed form: P = mu [ln(li/lo) - 1/(2 li^2) + 1/(2 lo^2)], mu = 2 C10."""
    ro = math.sqrt(ri ** 2 + RO ** 2 - RI ** 2)
    li, lo = ri / RI, ro / RO
    return 2 * c10 * (math.log(li / lo) - 0.5 / li ** 2 + 0.5 / lo ** 2)


@pytest.mark.parametrize("ri", [1.3, 1.47, 2.0])
def test_plane_strain_neo_hookean_matches_closed_form(ri):
    p = neo_hookean_plane_strain_pressure(0.0354, ri)
    assert exact.lumen_pressure([0.0354], RI, RO, ri) == pytest.approx(p, rel=1e-12)
    inner, outer, lz = tube_inflation_exact([0.0354], RI, RO, p, "fixed")
    assert lz == 1.0
    assert inner == pytest.approx(ri, rel=1e-12)
    assert outer == pytest.approx(math.sqrt(ri ** 2 + RO ** 2 - RI ** 2), rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("ends", ["fixed", "free"])
@pytest.mark.parametrize("coeffs", [[0.0354], SIX])
def test_quadrature_converged_and_volume_kept(ends, coeffs):
    a = exact.solve_inflation(coeffs, RI, RO, P, ends)
    b = exact.solve_inflation(coeffs, RI, RO, P, ends, n=400)
    np.testing.assert_allclose(a, b, rtol=1e-12)
    ri, ro, lz = a
    # incompressibility: the wall's volume per reference length is kept
    assert (ro ** 2 - ri ** 2) * lz == pytest.approx(RO ** 2 - RI ** 2, rel=1e-12)
    assert ri > RI and ro > RO


def test_free_ends_have_zero_axial_force_and_shorten():
    ri, ro, lz = tube_inflation_exact([0.0354], RI, RO, P, "free")
    assert lz < 1.0
    assert abs(exact.axial_force([0.0354], RI, RO, ri, lz, P)) < 1e-14
    # the through-wall axial stress integrates to zero over the deformed section
    r = np.linspace(ri, ro, 4001)
    s = exact.through_wall_stress([0.0354], RI, RO, P, "free", r)
    force = np.trapz(s["axial"] * 2 * np.pi * r, r)
    assert abs(force) < 1e-8 * P * np.pi * ri ** 2
    # fixed ends would need a tensile axial force
    ri_f, _, _ = tube_inflation_exact([0.0354], RI, RO, P, "fixed")
    assert exact.axial_force([0.0354], RI, RO, ri_f, 1.0, P) > 0


@pytest.mark.parametrize("ends", ["fixed", "free"])
def test_through_wall_stress_boundary_values_and_equilibrium(ends):
    ri, ro, lz = tube_inflation_exact(SIX, RI, RO, P, ends)
    r = np.linspace(ri, ro, 2001)
    s = exact.through_wall_stress(SIX, RI, RO, P, ends, r)
    assert s["radial"][0] == pytest.approx(-P, rel=1e-12)
    assert abs(s["radial"][-1]) < 1e-12
    # d(sigma_rr)/dr = (sigma_tt - sigma_rr) / r
    d = np.gradient(s["radial"], r, edge_order=2)
    np.testing.assert_allclose(d, (s["circumferential"] - s["radial"]) / r, rtol=1e-5, atol=1e-9)
    # global balance: P ri = int sigma_tt dr (half-tube free body)
    assert np.trapz(s["circumferential"], r) == pytest.approx(P * ri, rel=1e-6)


def test_pressure_radius_curve_is_monotone_and_starts_at_reference():
    ps = np.linspace(0.0, P, 6)
    ri, ro, lz = exact.pressure_radius_curve([0.0354], RI, RO, ps, "fixed")
    assert ri[0] == pytest.approx(RI) and ro[0] == pytest.approx(RO)
    assert np.all(np.diff(ri) > 0) and np.all(np.diff(ro) > 0)


def test_pressure_is_linear_in_coefficients():
    B = exact.pressure_basis(RI, RO, 1.5, 0.98, 6)
    assert B @ np.array(SIX) == pytest.approx(exact.lumen_pressure(SIX, RI, RO, 1.5, 0.98),
                                              rel=1e-13)


def test_bad_arguments():
    with pytest.raises(ValueError):
        tube_inflation_exact([0.0354], 2.0, 1.0, P, "fixed")
    with pytest.raises(ValueError):
        tube_inflation_exact([], RI, RO, P, "fixed")
    with pytest.raises(ValueError):
        tube_inflation_exact([0.0354], RI, RO, P, "open")
