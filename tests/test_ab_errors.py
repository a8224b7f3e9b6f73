"""Bad input raises ABInputError (a ValueError); numerical trouble raises NumericalError."""
import numpy as np
import pytest

import ab_models as ab

MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])


def test_error_classes():
    assert issubclass(ab.ABInputError, ValueError)
    assert issubclass(ab.NumericalError, RuntimeError)


def test_bad_inputs():
    p = np.random.default_rng(0).uniform(0, 0.1, (50, 3))
    with pytest.raises(ab.ABInputError, match="radii"):
        ab.build_bonds(p, np.full(50, -0.01), 1.2)
    with pytest.raises(ab.ABInputError, match="radius"):
        ab.make_tissue(p, 0.0)
    with pytest.raises(ab.ABInputError, match="cutoff"):
        ab.build_bonds(p, 0.015, 0.0)
    with pytest.raises(ab.ABInputError, match="non-negative"):
        ab.ForceField([0.05, -1.0, 0, 0, 0, 0])
    with pytest.raises(ab.ABInputError, match="non-negative"):
        ab.interaction_forces(p, 0.015, np.zeros((0, 2), int), [-0.1, 0, 0, 0, 0, 0])
    q = p.copy()
    q[3, 1] = np.nan
    with pytest.raises(ab.ABInputError, match="NaN"):
        ab.make_tissue(q, 0.015)
    with pytest.raises(ab.ABInputError, match="NaN"):
        ab.interaction_forces(q, 0.015, np.zeros((0, 2), int), MEDIA)
    with pytest.raises(ab.ABInputError, match="no agents"):
        ab.make_tissue(np.zeros((0, 3)), 0.015)
    t = ab.make_tissue(p, 0.015)
    with pytest.raises(ab.ABInputError):
        ab.follow_trajectory(t, ab.ForceField(MEDIA), np.zeros((3, 3)))


def test_coincident_agents_raise_numerical_error():
    p = np.random.default_rng(0).uniform(0, 0.1, (50, 3))
    q = p.copy()
    q[7] = q[8]
    with pytest.raises(ab.ABInputError, match="coincident agents.*input points (7 and 8|8 and 7)"):
        ab.make_tissue(q, 0.015)
    t = ab.make_tissue(p, 0.015)
    i, j = np.flatnonzero(t.order == 7)[0], np.flatnonzero(t.order == 8)[0]
    t.positions[i] = t.positions[j]  # driven onto each other later: the integrators stop
    t.invalidate()
    with pytest.raises(ab.NumericalError, match="NaN"):
        ab.equilibrate(t, ab.ForceField(MEDIA), max_iterations=10)


def test_hertz_pole_radius_ratio():
    from ab_models.interactions import HERTZ_RATIO_MAX
    assert 3.2433 < HERTZ_RATIO_MAX < 3.2434
    r = np.array([0.015, 0.015 * 3.3])
    with pytest.raises(ab.ABInputError, match="radius ratio"):
        ab.make_tissue(np.array([[0, 0, 0], [0.1, 0, 0]]), r)
    ab.make_tissue(np.array([[0, 0, 0], [0.1, 0, 0]]), [0.015, 0.015 * 3.24])
    # public API: fine up to the pole (force grows without bound), error at/beyond it
    r1, r2 = 4 * 0.015, 0.015
    reff = r1 * r2 / (r1 + r2)
    d_pole = r1 + r2 - 9 * np.pi ** 2 * reff / 16
    f = [-ab.interaction_forces(np.array([[0, 0, 0], [d, 0, 0]]), [r1, r2], np.zeros((0, 2), int), MEDIA)[0, 0]
         for d in (1.1 * d_pole, 1.01 * d_pole, 1.001 * d_pole)]
    assert np.all(np.isfinite(f)) and np.all(np.diff(f) > 0)
    for d in (d_pole, 0.5 * d_pole):
        with pytest.raises(ab.ABInputError, match="pole"):
            ab.interaction_forces(np.array([[0, 0, 0], [d, 0, 0]]), [r1, r2], np.zeros((0, 2), int), MEDIA)
