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
    p[7] = p[8]
    t = ab.make_tissue(p, 0.015)
    with pytest.raises(ab.NumericalError, match="NaN"):
        ab.equilibrate(t, ab.ForceField(MEDIA), max_iterations=10)
