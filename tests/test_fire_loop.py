"""The FIRE relaxation loop's parts against plain NumPy: one FIRE step (downhill, uphill,
capped) and its displacement bound, the overdamped step's bound, the displacement check
before the force pass, the neighbour-list rebuild (rows, their order, overflowing rows,
the grid's bounding box) and the SELL layout's lane order."""
import numpy as np
import pytest

import ab_models as ab
from ab_models import forces, neighbours, sell
from ab_models.forces import ForceStats

R = 0.015
MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])


def fire_step_np(x, v, f, mobile, dt, alpha, n_pos, p, dmax):
    """FIRE 2.0 (Guenole et al. 2020, Algorithm 2 with the mixing on the new velocity) in
    NumPy: returns (x, v, dt, alpha, n_pos) after one step from forces f (M,3) N."""
    x, v = x.copy(), v.copy()
    power = np.sum(f[mobile] * v[mobile])
    if power > 0:
        n_pos += 1
        if n_pos > p.nmin:
            dt, alpha = min(dt * p.finc, p.dtmax), alpha * p.falpha
    else:
        n_pos, dt, alpha = 0, max(dt * p.fdec, p.dtmin), p.astart
        x = np.where(mobile, x - 0.5 * dt * v, x)
        v = np.zeros_like(v)
    w = np.where(mobile, v + dt * f, 0.0)  # the semi-implicit Euler velocity
    ratio = np.sqrt(np.sum(w * w) / np.sum(f[mobile] ** 2))
    v = np.where(mobile, (1.0 - alpha) * w + alpha * ratio * f, 0.0)
    step = dt * np.sqrt(np.max(np.sum(v * v, axis=1)))
    if step > dmax:
        v = v * (dmax / step)
    return np.where(mobile, x + dt * v, x), v, dt, alpha, n_pos


def _stats(f, v, mobile):
    fm, vm = np.where(mobile, f, 0.0), np.where(mobile, v, 0.0)
    return ForceStats(float(np.sum(fm * vm)), float(np.sum(fm * fm)), float(np.sum(vm * vm)),
                      float(np.max(np.sum(fm * fm, axis=1))), 0.0, float(np.max(np.sum(vm * vm, axis=1))))


@pytest.mark.parametrize("case", ["downhill", "downhill_growing", "uphill", "capped"])
def test_fire_step_matches_numpy_reference(case):
    rng = np.random.default_rng(4)
    m = 500
    x = rng.uniform(0, 1, (m, 3))
    f = rng.normal(0, 1e-3, (m, 3))
    mobile = rng.random((m, 3)) > 0.2
    v = np.where(mobile, f * 2.0 + rng.normal(0, 1e-4, (m, 3)), 0.0)  # F.v > 0
    if case == "uphill":
        v = -v
    t = ab.make_tissue(x, R, cutoff=1.0)  # only for fire_init's time unit
    state = ab.fire_init(t, ab.ForceField(MEDIA))
    p = state.params
    state.velocity[:] = v
    state.n_pos = 7 if case == "downhill_growing" else 2
    state.alpha = 0.05
    dmax = 1e-9 if case == "capped" else 1.0
    ex, ev, edt, ealpha, enpos = fire_step_np(x, v, f, mobile, state.dt, state.alpha, state.n_pos, p, dmax)
    pos = x.copy()
    bound = ab.fire_step(state, pos, f, _stats(f, v, mobile), mobile, dmax)
    assert (state.dt, state.alpha, state.n_pos) == (edt, ealpha, enpos)
    np.testing.assert_allclose(state.velocity, ev, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(pos - x, ex - x, rtol=1e-10, atol=1e-22)
    assert np.array_equal(pos[~mobile], x[~mobile]) and not np.any(state.velocity[~mobile])
    step = np.sqrt(np.max(np.sum((pos - x) ** 2, axis=1)))
    assert step <= bound <= (dmax if case == "capped" else 20.0 * step) * (1 + 1e-6) + 1e-12  # a bound, not a loose one
    if case == "capped":
        assert step == pytest.approx(dmax, rel=1e-9)
    if case == "uphill":
        assert state.n_pos == 0 and state.alpha == p.astart


def test_overdamped_step_bound_is_the_largest_move():
    rng = np.random.default_rng(6)
    x = rng.uniform(0, 1, (300, 3))
    f = rng.normal(0, 1e-3, (300, 3))
    mobile = rng.random((300, 3)) > 0.3
    for rate, dmax in ((1.0, 1e9), (1.0, 1e-6)):
        pos = x.copy()
        bound = ab.fire.overdamped_step(pos, f, _stats(f, np.zeros_like(f), mobile), mobile, rate, dmax)
        step = np.sqrt(np.max(np.sum((pos - x) ** 2, axis=1)))
        assert step <= bound <= step * (1 + 1e-6) + 1e-12
        assert step == pytest.approx(min(rate * np.sqrt(np.max(np.sum(np.where(mobile, f, 0) ** 2, axis=1))), dmax))


def test_displacement_check_before_the_force_pass(monkeypatch):
    """With a displacement bound that does not rule out a rebuild, forces_and_stats rebuilds
    the outdated list before its one force pass; the forces and sums equal those of the
    check after the pass (two passes), bit for bit; a bound within the limit skips the check."""
    field = ab.ForceField(MEDIA)
    runs = {}
    for moved in (None, "bound", "small"):
        t = _block(4)
        nl = ab.NeighbourList(t)
        t.positions[7] += [0.6 * nl.skin, 0.0, 0.0]  # beyond the list's limit skin/2
        bound = 0.6 * nl.skin * (1 + 1e-9) if moved == "bound" else 1e-9 if moved == "small" else None
        passes = []
        real = forces.evaluate_forces
        monkeypatch.setattr(forces, "evaluate_forces", lambda *a: passes.append(1) or real(*a))
        f = np.empty_like(t.positions)
        v = np.ones_like(f)
        st = forces.forces_and_stats(t, field, nl, f, v, t.mobile, bound)
        monkeypatch.setattr(forces, "evaluate_forces", real)
        runs[moved] = (f, st, len(passes), nl.builds)
    f0, st0, n0, b0 = runs[None]
    f1, st1, n1, b1 = runs["bound"]
    assert (n0, b0, n1, b1) == (2, 2, 1, 2)
    assert np.array_equal(f0, f1) and st0 == st1 and st1.max_disp_sq == 0.0
    assert runs["small"][2:] == (2, 2)  # a (wrong) small bound: the check after the pass still rebuilds


def _block(seed=3):
    p = ab.seed_poisson_disc(None, [0, 0, 0], [0.25] * 3, ab.default_min_distance(R), seed=seed)
    t = ab.make_tissue(p, R, cutoff=1.5, rest_length="contact")
    t.positions[:] += np.random.default_rng(seed).normal(0, 0.004, t.positions.shape)  # non-bonded contacts
    return t


@pytest.mark.parametrize("skin", [R, 3 * R])
def test_neighbour_list_rows_match_brute_force_in_cell_scan_order(skin):
    t = _block()
    ptr, nbr, counts = neighbours.tissue_neighbour_list(t.positions, t.radius, skin, t.bond_ptr, t.bond_nbr)
    x = t.positions
    d2 = np.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=2)
    lim = t.radius[:, None] + skin + t.radius[None, :]
    lo, h = x.min(axis=0), (2 * R + skin) * (1.0 + 1e-12)  # the grid's cells (no coarsening at this size)
    dims = np.maximum(np.ceil(np.maximum(x.max(axis=0) - lo, h) / h).astype(int), 1)
    c = np.clip(((x - lo) / h).astype(int), 0, dims - 1)
    cell = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    assert counts.sum() > 50  # the perturbation made non-bonded contacts
    assert (skin == R) == (counts.max() <= neighbours.CAP)  # the larger skin: rows rescanned past the buffer
    for i in range(t.n_agents):
        bonds = t.bond_nbr[t.bond_ptr[i]:t.bond_ptr[i + 1]]
        row = nbr[ptr[i]:ptr[i + 1]]
        assert np.array_equal(row[:len(bonds)], bonds)
        cand = np.flatnonzero(d2[i] < lim[i] ** 2)
        cand = cand[(cand != i) & ~np.isin(cand, bonds)]
        expect = cand[np.lexsort((cand, cell[cand]))]  # cell-scan order: by cell, then agent
        assert np.array_equal(row[len(bonds):], expect), i


def test_grid_bounds_equal_numpy_with_nan():
    rng = np.random.default_rng(0)
    for m in (1, 3, 64, 65, 1001):
        p = rng.normal(size=(m, 3))
        for nan_at in (None, (m // 2, 1), (0, 2)):
            if nan_at is not None:
                p[nan_at] = np.nan
            lo, hi = neighbours._bounds(p)
            assert np.array_equal(lo, p.min(axis=0), equal_nan=True)
            assert np.array_equal(hi, p.max(axis=0), equal_nan=True)


def test_sell_lane_order_is_decreasing_count_stable_per_window():
    t = _block(5)
    nl = ab.NeighbourList(t)
    sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, None)
    deg = np.diff(nl.ptr)
    m, w = t.n_agents, sl.window
    expect = np.concatenate([w0 + np.argsort(-deg[w0:w0 + w], kind="stable") for w0 in range(0, m, w)])
    assert np.array_equal(sl.agent[:m], expect)
    assert np.all(sl.agent[m:] == expect[-1])
    width = np.zeros(len(sl.agent), int)
    width[:m] = deg[expect]
    assert np.array_equal(np.diff(sl.sptr), width.reshape(-1, sl.lanes).max(axis=1) * sl.lanes)
