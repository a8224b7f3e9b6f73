"""SELL neighbour-list copy and its kernel (ab_models.sell, sell_ir): layout invariants, forces
against the NumPy reference in both rest-length modes and with compressed bonds, at the
host's lane width and the other one, bitwise independence of the thread count and of the
block layout, integrator sums, the routing of ab_models.evaluate_forces and a new layout
with a rebuilt list."""
import os
import pathlib
import subprocess
import sys

import numba
import numpy as np
import pytest

import ab_models as ab
from ab_models import kernels, sell
from ab_models import reference as ref

MEDIA = np.array([0.05, 0, 0, 0, 0, 180.0])


def _tissue(rest_length="contact", seed=7, isolated=True):
    """Uniform-radius Poisson-disc block squeezed by 8 % and perturbed (bonds stretched and
    compressed, many non-bonded overlaps), plus one isolated agent far away (a row without
    entries); the agent count is not a multiple of 4 (so the last block has padding lanes)."""
    p = ab.seed_poisson_disc(None, [0, 0, 0], [0.3] * 3, 1.73 * 0.015, seed=seed)
    p = 0.92 * p + np.random.default_rng(seed).normal(0, 0.002, p.shape)
    if isolated:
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
        width = (sl.sptr[b + 1] - sl.sptr[b]) // sl.lanes
        for lane in range(sl.lanes):
            q = b * sl.lanes + lane
            if q >= m:
                continue
            e = sl.sptr[b] + np.arange(width) * sl.lanes + lane
            jj = sl.snbr[e].astype(np.int64)
            rows[int(sl.agent[q])] = (np.where(jj >= 0, jj, ~jj), jj >= 0, e)
    return rows


@pytest.mark.parametrize("lanes", [4, 8])
def test_layout_holds_every_row_in_order(lanes):
    t = _tissue()
    nl = ab.NeighbourList(t)
    m = t.n_agents
    sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, t.bond_rest, lanes=lanes)
    assert sl.lanes == lanes and len(sl.agent) % lanes == 0 and np.all(sl.sptr % lanes == 0)
    assert sorted(sl.agent[:m]) == list(range(m))                      # every agent in exactly one lane
    assert nl.n_entries > t.bond_ptr[-1] and sl.n_entries < 1.1 * nl.n_entries     # repulsion-only entries; little padding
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
    with pytest.raises(ValueError, match=f"multiple of {lanes}"):
        sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, window=lanes + 2, lanes=lanes)
    with pytest.raises(ValueError, match="lanes must be 4 or 8"):
        sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, lanes=6)


@pytest.mark.parametrize("rest_length", ["contact", "initial"])
@pytest.mark.parametrize("compression", ["none", "odd"])
def test_forces_match_reference(rest_length, compression):
    t = _tissue(rest_length)
    field = ab.ForceField(MEDIA, rest_length=rest_length,
                          bond_compression=compression)
    nl = ab.NeighbourList(t)
    f = ab.tissue_forces(t, field, nlist=nl)
    assert set(nl._sell) == {rest_length == "initial"}                 # routed to the SELL kernel
    rest = None if rest_length == "contact" else t.bond_rest_pairs()
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA, rest_length=rest,
                                   compress=compression == "odd")
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    assert np.all(f[-1] == 0.0) or np.abs(f[-1]).max() <= 1e-12 * np.abs(f0).max()


def _run(t, sl, field, v, threads, kernel=sell.forces_sell, rest=None, compress=False):
    """The SELL kernel with the integrator sums on ``threads`` threads: (forces, chunk sums)."""
    m = t.n_agents
    out = np.empty((m, 3))
    part = np.zeros((kernels.NCHUNK, 6))
    nt = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        kernel(t.positions, t.radius, sl.sptr, sl.snbr, 2 * float(t.radius[0]) if rest is None else rest, sl.agent,
               sl.window, sl.lanes, field.pair_table(1), field.B, compress, True, v, np.ascontiguousarray(t.mobile),
               t.reference, None, None, out, part)
    finally:
        numba.set_num_threads(nt)
    return out, part


def test_bitwise_independent_of_threads_and_layout_and_sums_match_general_kernel():
    t = _tissue()
    field = ab.ForceField(MEDIA)
    nl = ab.NeighbourList(t)
    m = t.n_agents
    v = np.random.default_rng(0).normal(0, 1, (m, 3))
    nt = numba.get_num_threads()
    res = {}
    for window in (sell.LANES, sell.WINDOW, 1024):
        sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, window=window)
        for threads in sorted({1, nt}):
            res[window, threads] = _run(t, sl, field, v, threads)
    f_ref = res[sell.WINDOW, 1][0]
    for (window, threads), (f, part) in res.items():
        assert np.array_equal(f, res[window, 1][0]) and np.array_equal(part, res[window, 1][1])  # any thread count
        # each lane sums its own row in order: the block an agent sits in does not matter
        assert np.array_equal(f, f_ref)
    out = np.empty((m, 3))
    part = np.zeros((kernels.NCHUNK, 6))
    kernels.forces_nl(t.positions, t.radius, nl.ptr, nl.nbr, t.bond_ptr, t.bond_rest, t.layer, field.pair_table(1),
                      1, field.B, True, False, False, np.zeros((1, 10)), t.reference, True, True, v,
                      np.ascontiguousarray(t.mobile), t.reference, out, part)
    assert np.abs(out - f_ref).max() <= 1e-13 * np.abs(out).max()
    s_csr, s_sell = kernels.reduce_parts(part), kernels.reduce_parts(res[sell.WINDOW, 1][1])
    assert np.allclose(s_sell, s_csr, rtol=1e-12, atol=0)


@pytest.mark.slow
@pytest.mark.parametrize("rest_length", ["contact", "initial"])
def test_other_lane_width_matches_reference_and_host_width(rest_length):
    """The width the host does not use (4 with AVX-512, else 8) through compile_sell_kernels:
    the same forces as the host width, to 1e-12 of the NumPy reference, with compression."""
    other = 4 if sell.LANES == 8 else 8
    t = _tissue(rest_length)
    field = ab.ForceField(MEDIA, rest_length=rest_length,
                          bond_compression="odd")
    nl = ab.NeighbourList(t)
    v = np.random.default_rng(1).normal(0, 1, (t.n_agents, 3))
    brest = t.bond_rest if rest_length == "initial" else None
    got = {}
    for lanes, kernel in ((sell.LANES, sell.forces_sell), (other, sell.compile_sell_kernels(other)[0])):
        sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, brest, lanes=lanes)
        got[lanes] = _run(t, sl, field, v, numba.get_num_threads(), kernel, sl.srest, True)
    assert np.array_equal(got[4][0], got[8][0])   # one vector op per entry in either width: same IEEE results
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA,
                                   rest_length=None if brest is None else t.bond_rest_pairs(), compress=True)
    assert np.abs(got[other][0] - f0).max() <= 1e-12 * np.abs(f0).max()
    sl4 = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, brest, lanes=other)
    with pytest.raises(ValueError, match="lane count"):
        _run(t, sl4, field, v, 1, sell.forces_sell, sl4.srest, True)


@pytest.mark.slow
@pytest.mark.parametrize("lanes", [4, 8])
def test_padding_lanes_of_the_last_block_store_nothing(lanes):
    """The last block's padding lanes repeat a real agent (with no entries): its force must
    be the real lane's, not the padding lane's zero."""
    t = _tissue(isolated=False)
    field = ab.ForceField(MEDIA)
    nl = ab.NeighbourList(t)
    sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, lanes=lanes)
    last = int(sl.agent[-1])
    assert t.n_agents % lanes and np.all(sl.agent[t.n_agents:] == last)
    v = np.zeros((t.n_agents, 3))
    f, _ = _run(t, sl, field, v, 1, sell.compile_sell_kernels(lanes)[0])
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA)
    assert np.abs(f0[last]).max() > 1e-3 * np.abs(f0).max()
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()


@pytest.mark.slow
@pytest.mark.parametrize("rest_length", ["contact", "initial"])
def test_volumetric_term_on_both_lane_widths(rest_length):
    """The volumetric terms (Q_i, K V (J_i - 1) J_i) from the SELL rows equal
    volumetric.agent_terms from the bond CSR (agents with < 3 bonds or a poor span give zero
    rows in both), and the forces with the term match the NumPy reference, at both widths;
    tissue_forces routes the term to the SELL kernels."""
    from ab_models import volumetric
    k_mod, v_agent = 0.4, 3.0e-5
    t = _tissue(rest_length)
    field = ab.ForceField(MEDIA, rest_length=rest_length,
                          bond_compression="odd", volume_modulus=k_mod, agent_volume=v_agent)
    t.positions[:] = t.reference @ np.array([[1.04, 0.02, 0.0], [0.0, 0.99, 0.01], [0.0, 0.0, 1.01]]).T
    t.positions[:] += np.random.default_rng(5).normal(0, 0.001, t.positions.shape)
    t.invalidate()
    nl = ab.NeighbourList(t)
    q0 = volumetric.agent_terms(t.positions, t.reference, t.bond_ptr, t.bond_nbr, k_mod, v_agent)
    zero = ~np.any(q0 != 0, axis=1)
    assert 0 < zero.sum() < 0.2 * t.n_agents             # the isolated agent and a few poorly spanned ones
    tb = t.bonds()
    rest = t.radius[tb[:, 0]] + t.radius[tb[:, 1]] if rest_length == "contact" else t.bond_rest_pairs()
    f0 = ref.interaction_forces_np(t.positions, t.radius, tb, MEDIA, rest_length=rest, compress=True,
                                   volume_modulus=k_mod, agent_volume=v_agent, reference_positions=t.reference)
    fb = ref.interaction_forces_np(t.positions, t.radius, tb, MEDIA, rest_length=rest, compress=True)
    assert np.abs(f0 - fb).max() > 1e-2 * np.abs(f0).max()  # the term is there
    brest = t.bond_rest if rest_length == "initial" else None
    for lanes in (4, 8):
        forces, terms = sell.compile_sell_kernels(lanes)
        sl = sell.sell_layout(nl.ptr, nl.nbr, t.bond_ptr, brest, lanes=lanes)
        q = np.full((t.n_agents, 10), np.nan)
        terms(t.positions, t.reference, sl.sptr, sl.snbr, sl.agent, sl.lanes, k_mod * v_agent, volumetric.SPAN_MIN, q)
        assert np.array_equal(~np.any(q != 0, axis=1), zero)
        assert np.abs(q - q0).max() <= 1e-13 * np.abs(q0).max()
        out = np.empty((t.n_agents, 3))
        forces(t.positions, t.radius, sl.sptr, sl.snbr, 2 * float(t.radius[0]) if brest is None else sl.srest,
               sl.agent, sl.window, sl.lanes, field.pair_table(1), field.B, True, False, np.zeros_like(out), t.mobile, nl.x0, q,
               t.reference, out, np.zeros((kernels.NCHUNK, 6)))
        assert np.abs(out - f0).max() <= 1e-12 * np.abs(f0).max()
    f = ab.tissue_forces(t, field, nlist=nl)
    assert nl._sell and np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()


def test_non_contiguous_arrays_take_the_sell_path_through_copies():
    """The SELL kernels take C-contiguous arrays: tissue_forces copies other layouts in and out."""
    t = _tissue()
    field = ab.ForceField(MEDIA, volume_modulus=0.4, agent_volume=3.0e-5)
    f_c = ab.tissue_forces(t, field)
    t.positions = np.asfortranarray(t.positions)
    t.reference = np.asfortranarray(t.reference)
    out = np.asfortranarray(np.empty((t.n_agents, 3)))
    assert ab.tissue_forces(t, field, out=out) is out and np.array_equal(out, f_c)


def test_rebuilt_list_gets_a_new_layout():
    t = _tissue()
    field = ab.ForceField(MEDIA)
    nl = ab.NeighbourList(t)
    ab.tissue_forces(t, field, nlist=nl)
    old = nl._sell[False]
    t.positions[:] *= 1.02  # moves the outer agents by more than skin / 2
    f = ab.tissue_forces(t, field, nlist=nl)
    assert nl.builds == 2 and nl._sell[False] is not old
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()


HASWELL = ("+64bit,+avx,+avx2,+bmi,+bmi2,+cmov,+cx16,+cx8,+f16c,+fma,+fsgsbase,+fxsr,+lzcnt,+mmx,+movbe,+pclmul,"
           "+popcnt,+rdrnd,+sahf,+sse,+sse2,+sse3,+sse4.1,+sse4.2,+ssse3,+xsave,+xsaveopt")
_AVX2_SCRIPT = """
import sys
import numpy as np
from ab_models import sell
c = np.load(sys.argv[1])
sl = sell.sell_layout(c["ptr"], c["nbr"], c["bptr"])
m = len(c["pos"])
out = np.empty((m, 3))
part = np.zeros((64, 6))
sell.forces_sell(c["pos"], c["rad"], sl.sptr, sl.snbr, 2 * float(c["rad"][0]), sl.agent, sl.window, sl.lanes,
                 c["coef"], float(c["b"]), False, True, np.zeros((m, 3)), c["mobile"], c["pos"], None, None, out, part)
asm = "".join(sell.forces_sell.inspect_asm().values())
err = np.abs(out - c["f0"]).max() / np.abs(c["f0"]).max()
print("lanes", sl.lanes, "zmm", "zmm" in asm, "ymm", "ymm" in asm, "err", err)
"""


@pytest.mark.slow
def test_avx2_target_runs_four_lanes_and_matches_reference(tmp_path):
    """A compile target without AVX-512 (an AVX2 machine's NUMBA_CPU_NAME / NUMBA_CPU_FEATURES,
    in a fresh process with its own Numba cache): 4 lanes, 256-bit code only, forces within
    1e-12 of the NumPy reference."""
    t = _tissue()
    nl = ab.NeighbourList(t)
    field = ab.ForceField(MEDIA)
    f0 = ref.interaction_forces_np(t.positions, t.radius, t.bonds(), MEDIA)
    np.savez(tmp_path / "case.npz", pos=t.positions, rad=t.radius, ptr=nl.ptr, nbr=nl.nbr, bptr=t.bond_ptr,
             coef=field.pair_table(1), b=field.B, mobile=np.ascontiguousarray(t.mobile), f0=f0)
    env = dict(os.environ, NUMBA_CPU_NAME="haswell", NUMBA_CPU_FEATURES=HASWELL,
               NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    r = subprocess.run([sys.executable, "-c", _AVX2_SCRIPT, str(tmp_path / "case.npz")], env=env, text=True,
                       capture_output=True, timeout=900, cwd=pathlib.Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr[-3000:]
    words = r.stdout.split()
    assert words[:6] == ["lanes", "4", "zmm", "False", "ymm", "True"], r.stdout
    assert float(words[7]) <= 1e-12, r.stdout
