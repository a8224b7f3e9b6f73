"""SELL-4 neighbour-list copy and its kernel (ab_models.sell): layout invariants, forces
against the NumPy reference in both rest-length modes and with compressed bonds, bitwise
independence of the thread count, the block layout changing round-off only, integrator
sums, the routing in ab_models.dynamics and a new layout with a rebuilt list."""
import numba
import numpy as np
import pytest

import ab_models as ab
from ab_models import kernels, sell
from ab_models import reference as ref
from ab_models.dynamics import neighbour_list

MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])


def _tissue(rest_length="contact", seed=7):
    """Uniform-radius Poisson-disc block squeezed by 8 % and perturbed (bonds stretched and
    compressed, many non-bonded overlaps), plus one isolated agent far away (a row without
    entries); the agent count is not a multiple of 4."""
    p = ab.seed_poisson_disc(None, [0, 0, 0], [0.3] * 3, 1.73 * 0.015, seed=seed)
    p = 0.92 * p + np.random.default_rng(seed).normal(0, 0.002, p.shape)
    p = np.vstack([p, [[1.0, 1.0, 1.0]]])
    if len(p) % 4 == 0:
        p = p[1:]
    t = ab.make_tissue(p, 0.015, cutoff=1.5, rest_length=rest_length)
    t.positions[:] += np.random.default_rng(seed + 1).normal(0, 0.001, t.positions.shape)
    t.invalidate()
    return t


def _decode(sl, m):
    """Each agent's SELL row as (neighbours, bonded flags), lanes read back column-major."""
    rows = {}
    for b in range(len(sl.sptr) - 1):
        width = (sl.sptr[b + 1] - sl.sptr[b]) // sell.LANES
        for lane in range(sell.LANES):
            q = b * sell.LANES + lane
            if q >= m:
                continue
            e = sl.sptr[b] + np.arange(width) * sell.LANES + lane
            jj = sl.snbr[e].astype(np.int64)
            rows[int(sl.agent[q])] = (np.where(jj >= 0, jj, ~jj), jj >= 0, e)
    return rows


def test_layout_holds_every_row_in_order():
    t = _tissue()
    nl = neighbour_list(t)
    m = t.n_agents
    sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, t.bond_rest)
    assert sorted(sl.agent[:m]) == list(range(m))                      # every agent in exactly one lane
    assert np.sum(nl.n_contact) > 0 and sl.n_entries < 1.1 * nl.n_entries     # repulsion-only entries; little padding
    assert np.all(sl.agent // sell.WINDOW == np.minimum(np.arange(len(sl.agent)), m - 1) // sell.WINDOW)
    rows = _decode(sl, m)
    for i in range(m):
        j, bonded, e = rows[i]
        n = nl.ptr[i + 1] - nl.ptr[i]
        nb = t.bond_ptr[i + 1] - t.bond_ptr[i]
        assert np.array_equal(j[:n], nl.nbr[nl.ptr[i]:nl.ptr[i + 1]])   # the list's row, same order
        assert np.all(j[n:] == i) and np.all(bonded[:nb]) and not np.any(bonded[nb:n])
        assert np.array_equal(sl.srest[e[:nb]], t.bond_rest[t.bond_ptr[i]:t.bond_ptr[i + 1]])
    assert len(rows[m - 1][0]) == 0 or np.all(rows[m - 1][0] == m - 1)  # the isolated agent (last in its window)
    with pytest.raises(ValueError, match="multiple of 4"):
        sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, window=6)


@pytest.mark.parametrize("rest_length", ["contact", "initial"])
@pytest.mark.parametrize("compression", ["none", "odd"])
def test_forces_match_reference(rest_length, compression):
    t = _tissue(rest_length)
    field = ab.ForceField(MEDIA, rest_length="contact" if rest_length == "contact" else "tissue",
                          bond_compression=compression)
    f = ab.tissue_forces(t, field)
    assert set(t._nlist._sell) == {rest_length == "initial"}             # routed to the SELL kernel
    rest = None if rest_length == "contact" else t.bond_rest_pairs()
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA, rest_length=rest,
                                   compress=compression == "odd")
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    assert np.all(f[-1] == 0.0) or np.abs(f[-1]).max() <= 1e-12 * np.abs(f0).max()


def _run(t, sl, field, v, window_threads):
    m = t.n_agents
    out = np.empty((m, 3))
    part = np.zeros((kernels.NCHUNK, 6))
    numba.set_num_threads(window_threads)
    sell.forces_sell(t.positions, t.radius, sl.sptr, sl.snbr, 2 * float(t.radius[0]), sl.agent, sl.window,
                     field.pair_table(1),
                     field.B, False, True, v, np.ascontiguousarray(t.mobile), t._nlist.x0, out, part)
    return out, part


def test_bitwise_independent_of_threads_and_layout_and_sums_match_csr_kernel():
    t = _tissue()
    field = ab.ForceField(MEDIA)
    nl = neighbour_list(t)
    m = t.n_agents
    v = np.random.default_rng(0).normal(0, 1, (m, 3))
    nt = numba.get_num_threads()
    try:
        res = {}
        for window in (4, sell.WINDOW, 1024):
            sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, window=window)
            for threads in sorted({1, nt}):
                res[window, threads] = _run(t, sl, field, v, threads)
    finally:
        numba.set_num_threads(nt)
    f_ref = res[sell.WINDOW, 1][0]
    for (window, threads), (f, part) in res.items():
        assert np.array_equal(f, res[window, 1][0]) and np.array_equal(part, res[window, 1][1])  # any thread count
        # each agent sums its own row in order; the block width (its padding) only changes how
        # LLVM's unrolled partial sums are combined
        assert np.abs(f - f_ref).max() <= 1e-14 * np.abs(f_ref).max()
    out = np.empty((m, 3))
    part = np.zeros((kernels.NCHUNK, 6))
    kernels.forces_nl_fast(t.positions, t.radius, nl.ptr, nl.nbr, t.bond_ptr, t.bond_rest, t.layer, field.pair_table(1),
                           1, field.B, True, False, False, np.zeros((1, 10)), t.reference, True, True, v,
                           np.ascontiguousarray(t.mobile), nl.x0, out, part)
    assert np.abs(out - f_ref).max() <= 1e-13 * np.abs(out).max()
    s_csr, s_sell = kernels.reduce_parts(part), kernels.reduce_parts(res[sell.WINDOW, 1][1])
    assert np.allclose(s_sell, s_csr, rtol=1e-12, atol=0)


def test_rebuilt_list_gets_a_new_layout():
    t = _tissue()
    field = ab.ForceField(MEDIA)
    ab.tissue_forces(t, field)
    old = t._nlist
    t.positions[:] *= 1.02  # moves the outer agents by more than skin / 2
    f = ab.tissue_forces(t, field)
    assert t._nlist is not old and t._nlist._sell[False] is not old._sell[False]
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
