"""Cylindrical components and (x, r) binning against exact fields."""
import numpy as np
import pytest

from coupling.cylindrical import cylindrical_components
from multiscale.binning import BinGrid, compare_bins


def random_ring_points(n, rng, ri=1.0, ro=2.0, length=3.0):
    r = rng.uniform(ri, ro, n)
    t = rng.uniform(0, 2 * np.pi, n)
    x = rng.uniform(0, length, n)
    return np.column_stack([x, r * np.cos(t), r * np.sin(t)]), r, t


def test_cylindrical_components_of_a_known_tensor():
    rng = np.random.default_rng(1)
    pts, r, t = random_ring_points(200, rng)
    s_tt, s_rr, s_xx = rng.normal(size=(3, 200))
    stress = np.zeros((200, 3, 3))
    for p in range(200):
        er = np.array([0, np.cos(t[p]), np.sin(t[p])])
        et = np.array([0, -np.sin(t[p]), np.cos(t[p])])
        ex = np.array([1.0, 0, 0])
        stress[p] = s_tt[p] * np.outer(et, et) + s_rr[p] * np.outer(er, er) + s_xx[p] * np.outer(ex, ex)
    out = cylindrical_components(pts, stress)
    np.testing.assert_allclose(out, np.column_stack([s_tt, s_rr, s_xx]), atol=1e-12)


def test_points_on_axis_are_rejected():
    with pytest.raises(ValueError, match="axis"):
        cylindrical_components(np.zeros((1, 3)), np.zeros((1, 3, 3)))


def test_bin_average_of_a_bin_wise_constant_field_is_exact():
    rng = np.random.default_rng(2)
    pts, r, _ = random_ring_points(5000, rng)
    grid = BinGrid.covering((0.0, 3.0), (1.0, 2.0), 0.32)
    assert (grid.nx, grid.nr) == (9, 3)  # 3.0/0.32 = 9.4 and 1.0/0.32 = 3.1: slivers join the last bins
    ix, ir = grid.index(pts)
    assert ix.max() == 8 and ir.max() == 2
    values = (ix * 10 + ir).astype(float)
    mean, count = grid.average(pts, values)
    assert count.sum() == 5000
    filled = count > 0
    expect = (np.arange(9)[:, None] * 10 + np.arange(3)[None, :]).astype(float)
    np.testing.assert_allclose(mean[..., 0][filled], expect[filled])


def test_compare_bins_matches_hand_computation():
    fe = np.zeros((2, 1, 3)); ab = np.zeros((2, 1, 3))
    fe[..., 0] = [[1.0], [2.0]]; ab[..., 0] = [[1.5], [1.0]]
    fe[..., 1] = [[-1.0], [-1.0]]; ab[..., 1] = [[-1.0], [-1.0]]
    fe[..., 2] = [[1.0], [1.0]]; ab[..., 2] = [[2.0], [0.0]]
    counts = np.ones((2, 1))
    out = compare_bins(fe, ab, counts, counts)
    c = out["circumferential"]
    assert c["fe_mean_mpa"] == pytest.approx(1.5)
    assert c["ab_mean_mpa"] == pytest.approx(1.25)
    assert c["average_inaccuracy_pct"] == pytest.approx(100 * (0.5 + 0.5) / 2)
    assert c["robust_inaccuracy_pct"] == pytest.approx(100 * 0.75 / 1.5)
    assert out["radial"]["average_inaccuracy_pct"] == pytest.approx(0.0)
    assert out["axial"]["average_inaccuracy_pct"] == pytest.approx(100.0)


def test_compare_bins_without_overlap_is_an_error():
    fe = np.zeros((1, 1, 3))
    with pytest.raises(ValueError, match="do not overlap"):
        compare_bins(fe, fe, np.ones((1, 1)), np.zeros((1, 1)))
