"""Poisson-disc seeding: guaranteed min distance, determinism, thread independence,
near-maximality, domain masks, per-cell seeding, bad input."""
import numba
import numpy as np
import pytest
from scipy.spatial import cKDTree

import ab_models as ab
from ab_models.seeding import seed_per_cell, seed_poisson_disc

D = 0.03


def tube(ri, ro, length):
    def inside(q):
        r2 = q[:, 1] ** 2 + q[:, 2] ** 2
        return (r2 >= ri * ri) & (r2 <= ro * ro) & (q[:, 0] >= 0) & (q[:, 0] <= length)
    return inside


def test_min_distance_determinism_and_threads():
    lo, up = [0, 0, 0], [0.6, 0.4, 0.5]
    nt = numba.get_num_threads()
    numba.set_num_threads(1)
    p1 = seed_poisson_disc(None, lo, up, D, seed=4)
    numba.set_num_threads(nt)
    p2 = seed_poisson_disc(None, lo, up, D, seed=4)
    assert np.array_equal(p1, p2)
    assert not np.array_equal(p1[:100], seed_poisson_disc(None, lo, up, D, seed=5)[:100])
    d, _ = cKDTree(p1).query(p1, k=2)
    assert d[:, 1].min() >= D
    assert np.all(p1 >= lo) and np.all(p1 <= up)
    # near-maximal: no hole of radius 2d away from the faces
    probe = np.random.default_rng(0).uniform([0.1, 0.1, 0.1], [0.5, 0.3, 0.4], (20000, 3))
    dist, _ = cKDTree(p1).query(probe)
    assert dist.max() < 2 * D
    # Bridson density for k = 30: n d^3 ~ 0.55-0.65
    assert 0.5 < len(p1) * D ** 3 / np.prod(np.subtract(up, lo)) < 0.7


def test_tube_domain_uniform_density():
    ri, ro, length = 0.5, 0.8, 0.6
    p = seed_poisson_disc(tube(ri, ro, length), [0, -ro, -ro], [length, ro, ro], D, seed=1)
    r = np.hypot(p[:, 1], p[:, 2])
    assert r.min() >= ri and r.max() <= ro and p[:, 0].min() >= 0 and p[:, 0].max() <= length
    d, _ = cKDTree(p).query(p, k=2)
    assert d[:, 1].min() >= D
    # count per angular sector (no preferred direction of the slab decomposition)
    th = np.arctan2(p[:, 2], p[:, 1])
    counts = np.histogram(th, bins=8, range=(-np.pi, np.pi))[0]
    assert counts.std() / counts.mean() < 0.05
    vol = np.pi * (ro ** 2 - ri ** 2) * length
    assert 0.45 < len(p) * D ** 3 / vol < 0.7


def test_per_cell_seeding():
    n = 3
    h = 0.1
    lows = np.array([(i, j, k) for i in range(n) for j in range(n) for k in range(n)], float) * h
    ups = lows + h

    def owner(q):
        idx = np.floor(q / h).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < n), axis=1)
        return np.where(ok, (idx[:, 0] * n + idx[:, 1]) * n + idx[:, 2], -1)

    pts, cell = seed_per_cell(lows, ups, owner, D, seed=2)
    assert np.array_equal(owner(pts), cell)
    assert np.all(np.diff(cell) >= 0) and len(np.unique(cell)) == n ** 3
    for e in range(n ** 3):
        q = pts[cell == e]
        if len(q) > 1:
            assert cKDTree(q).query(q, k=2)[0][:, 1].min() >= D
    # cells are seeded independently: interfaces have pairs closer than d
    assert cKDTree(pts).query(pts, k=2)[0][:, 1].min() < D
    pts2, cell2 = seed_per_cell(lows, ups, owner, D, seed=2)
    assert np.array_equal(pts, pts2) and np.array_equal(cell, cell2)


def test_seeding_bad_input():
    with pytest.raises(ab.ABInputError, match="empty domain"):
        seed_poisson_disc(lambda q: np.zeros(len(q), bool), [0, 0, 0], [1, 1, 1], D)
    with pytest.raises(ab.ABInputError, match="empty box"):
        seed_poisson_disc(None, [0, 0, 0], [1, 0, 1], D)
    with pytest.raises(ab.ABInputError, match="min_distance"):
        seed_poisson_disc(None, [0, 0, 0], [1, 1, 1], -0.1)
    with pytest.raises(ab.ABInputError, match="does not fit"):
        seed_poisson_disc(None, [0, 0, 0], [0.01, 0.01, 0.01], 0.1)
    with pytest.raises(ab.ABInputError, match="too small"):
        seed_poisson_disc(None, [0, 0, 0], [10, 10, 10], 1e-5)
    with pytest.raises(ab.ABInputError, match="min_distance"):
        seed_per_cell([[0, 0, 0]], [[1, 1, 1]], lambda q: np.zeros(len(q), int), 0.0)
