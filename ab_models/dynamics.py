"""Tissue-level forces, virial stress and integrators (FIRE, overdamped, trajectory driving).

Neighbour list: a merged CSR of bonds plus all non-bonded pairs within r_i + r_j + skin
(skin = ``SKIN_FACTOR`` x the smallest radius), rebuilt when some agent has moved more than
skin/2 since the last build (then no pair can have come into contact unseen).
"""
import hashlib
import os
import time
from dataclasses import dataclass, asdict

import numpy as np

from . import integrate_kernels as ik
from . import kernels, sell, volumetric
from ._atomic import atomic_path
from .errors import ABInputError, NumericalError
from .forcefield import ForceField, characteristic_force, characteristic_stiffness
from .interactions import _volume
from .neighbours import tissue_neighbour_list

SKIN_FACTOR = 1.0  # skin = R_min: candidates within r_i + r_j + R_min (= 3r: with bond cutoff 1.5 all of them are bonded at creation, so a larger skin costs no entries and saves rebuilds)
GRADIENT_SAFETY = 1.5  # margin on the increment's strain estimated from the neighbour pairs (follow_trajectory)
COORDINATION = 12.0  # stiffness scale multiplier for step-size bounds


class NeighbourList:
    """Tissue neighbour list (see ``neighbours.tissue_neighbour_list``): ptr (M+1,) int64,
    nbr (E,) int32; row i = the bonds of i (bond-CSR order) then the non-bonded agents
    within r_i + r_j + skin. x0: the positions it was built at."""

    def __init__(self, tissue, skin):
        t = tissue
        self.ptr, self.nbr, self.n_contact = tissue_neighbour_list(t.positions, t.radius, skin, t.bond_ptr,
                                                                   t.bond_nbr)
        self.x0 = t.positions.copy()
        self.skin = skin
        self.n_layers = t.n_layers
        self.uniform = bool(t.radius.min() == t.radius.max())
        self.rmax = float(t.radius.max())
        self.strain = 0.0  # Lipschitz bound of the prescribed motion carried along since the build
        self.builds = 1
        self._sell = {}  # entry_rest -> sell.SellList, built on first use (sell_list)

    def sell_list(self, tissue, entry_rest):
        """SELL copy of this list (``ab_models.sell``), with the bond rest lengths if
        ``entry_rest``; built on first use and kept until the list is rebuilt."""
        sl = self._sell.get(entry_rest)
        if sl is None:
            sl = sell.sell_layout(self.ptr, self.nbr, tissue.bond_ptr, tissue.bond_rest if entry_rest else None)
            self._sell[entry_rest] = sl
        return sl

    def limit2(self):
        """Squared largest displacement (relative to x0) that keeps the list valid.

        A pair missing from the list had d0 >= r_i + r_j + skin at the build. If x0 was
        carried along by a prescribed motion g with |g_i - g_j| <= strain |x0_i - x0_j|
        (``follow_trajectory``) and no agent moved more than u away from x0 + g, then
        d >= (r_i + r_j + skin)(1 - strain) - 2 u >= r_i + r_j as long as
        u <= (skin - strain (2 r_max + skin)) / 2. Without prescribed motion (strain 0)
        this is the usual skin/2; a negative limit forces a rebuild."""
        lim = 0.5 * (self.skin - self.strain * (2.0 * self.rmax + self.skin))
        return lim * lim if lim > 0.0 else -1.0

    @property
    def n_entries(self):
        return int(self.ptr[-1])


def _new_list(tissue, old=None):
    skin = SKIN_FACTOR * float(tissue.radius.min()) if old is None else old.skin
    nl = NeighbourList(tissue, skin)
    if old is not None:
        nl.builds = old.builds + 1
    tissue._nlist = nl
    return nl


def _current_list(tissue):
    nl = tissue._nlist
    if nl is None or nl.x0.shape != tissue.positions.shape:
        return _new_list(tissue)
    return nl


def _follow_sources(tissue, a=None, displacement=False):
    """Mirror images follow their sources after a position update (``ab_models.symmetry``):
    rows n_real.. of ``a`` (default tissue.positions) are set from their sources. No-op
    for a tissue without images."""
    im = tissue.images
    if im is not None:
        im.apply(tissue.positions if a is None else a, displacement)


def neighbour_list(tissue):
    """The tissue's neighbour list, rebuilt if some agent moved more than skin/2."""
    nl = _current_list(tissue)
    if not ik.max_displacement2(tissue.positions, nl.x0) <= nl.limit2():
        nl = _new_list(tissue, nl)
    return nl



NO_VOLUMETRIC = np.zeros((1, 10))


def volumetric_terms(tissue, field, sl=None):
    """(M,10) per-agent terms of the volumetric energy (``ab_models.volumetric.agent_terms``)
    at the current positions, or a dummy (1,10) array if the field has none; from the SELL
    layout sl (``sell.volumetric_terms_sell``) if given, else from the bond CSR."""
    if not field.volumetric:
        return NO_VOLUMETRIC
    q = tissue._vol_q
    if q is None or q.shape[0] != tissue.n_agents:
        q = tissue._vol_q = np.empty((tissue.n_agents, 10))
    if sl is None:
        return volumetric.agent_terms(tissue.positions, tissue.reference, tissue.bond_ptr, tissue.bond_nbr,
                                      field.volume_modulus, field.agent_volume, tissue.images, out=q)
    sell.volumetric_terms_sell(np.ascontiguousarray(tissue.positions), np.ascontiguousarray(tissue.reference),
                               sl.sptr, sl.snbr, sl.agent, sl.lanes,
                               float(field.volume_modulus) * float(field.agent_volume), volumetric.SPAN_MIN, q)
    return volumetric.mirror_image_terms(q, tissue.images)


def _kernel_call(tissue, field, nl, out, stats, v, mobile):
    """Forces into out with the fastest kernel for the case: uniform radius and one
    coefficient set on the SELL list (``ab_models.sell``; the volumetric terms from it too),
    else ``kernels.forces_nl``. Returns the per-chunk integrator sums (NCHUNK,6) if ``stats``."""
    table = field.pair_table(nl.n_layers)
    part = np.zeros((kernels.NCHUNK, 6))
    if nl.uniform and table.shape[0] == 1:
        sl = nl.sell_list(tissue, not field.contact_rest)
        rest = 2.0 * float(tissue.radius[0]) if field.contact_rest else sl.srest
        q, ref = (volumetric_terms(tissue, field, sl), tissue.reference) if field.volumetric else (None, None)
        res = out if out.flags.c_contiguous else np.empty_like(out, order="C")  # the SELL kernels take C arrays
        sell.forces_sell(np.ascontiguousarray(tissue.positions), tissue.radius, sl.sptr, sl.snbr, rest, sl.agent,
                         sl.window, sl.lanes, table, field.B, field.compress, stats, v, mobile, nl.x0, q,
                         None if ref is None else np.ascontiguousarray(ref), res, part)
        if res is not out:
            out[:] = res
        return part
    q = volumetric_terms(tissue, field)
    kernels.forces_nl(tissue.positions, tissue.radius, nl.ptr, nl.nbr, tissue.bond_ptr, tissue.bond_rest,
                      tissue.layer, table, int(nl.n_layers), field.B, field.contact_rest, field.compress,
                      field.volumetric, q, tissue.reference, nl.uniform, stats, v, mobile, nl.x0, out, part)
    return part


def forces_and_stats(tissue, field, out, v, mobile):
    """Forces into ``out`` and (sum F.v, sum |F|^2, sum |v|^2, max |F_i|^2, max |v_i|^2)
    over mobile axes, in one pass over the neighbour list; the list's displacement check is fused in
    (if some agent moved more than skin/2 the list is rebuilt and the forces recomputed)."""
    nl = _current_list(tissue)
    st = kernels.reduce_parts(_kernel_call(tissue, field, nl, out, True, v, mobile))
    if not st[4] <= nl.limit2():
        nl = _new_list(tissue, nl)
        st = kernels.reduce_parts(_kernel_call(tissue, field, nl, out, True, v, mobile))
    return st[[0, 1, 2, 3, 5]]


def _check_field(field):
    if not isinstance(field, ForceField):
        raise ABInputError(f"expected an ab_models.ForceField, got {type(field).__name__}")


def tissue_forces(tissue, field, out=None):
    """Interaction forces (M,3) in N on every agent (all axes; masks are applied by the
    integrators): Hertz repulsion between all overlapping agents plus bonds."""
    _check_field(field)
    nl = neighbour_list(tissue)
    if out is None:
        out = np.empty_like(tissue.positions)
    _kernel_call(tissue, field, nl, out, False, out, tissue.mobile)
    return out


def tissue_virial_stress(tissue, field, volume=None):
    """Per-agent virial stress (M,3,3) MPa, tension positive; volume None = sphere volume
    4/3 pi R^3 (paper eq. 4), else a scalar or (M,) tissue volume per agent (mm^3)."""
    _check_field(field)
    nl = neighbour_list(tissue)
    vol = _volume(volume, tissue.radius)
    out = np.empty((tissue.n_agents, 3, 3))
    kernels.virial_nl(tissue.positions, tissue.radius, nl.ptr, nl.nbr, tissue.bond_ptr, tissue.bond_rest,
                      tissue.layer, field.pair_table(nl.n_layers), int(nl.n_layers), field.B, field.contact_rest,
                      field.compress, field.volumetric, volumetric_terms(tissue, field), vol, out)
    return out


@dataclass
class EquilibrationReport:
    converged: bool
    iterations: int
    max_force_ratio: float
    method: str
    characteristic_force_n: float
    neighbour_rebuilds: int = 0
    resumed_from: int = 0
    wall_s: float = 0.0

    def as_dict(self):
        return asdict(self)

    def __getitem__(self, key):  # dict-style access
        return getattr(self, key)


def _fingerprint(tissue, field, method):
    h = hashlib.sha1()
    for a in (tissue.reference, tissue.mobile, tissue.radius, field.coefficients):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(f"{field.B}|{field.rest_length}|{field.bond_compression}|{field.volume_modulus}|{field.agent_volume}|"
             f"{method}".encode())
    return h.hexdigest()


def _save_checkpoint(path, tissue, state, fp):
    import h5py
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("positions", data=tissue.positions)
            f.create_dataset("velocity", data=state["v"])
            for k in ("iteration", "dt", "alpha", "n_pos"):
                f.attrs[k] = state[k]
            f.attrs["fingerprint"] = fp


def _load_checkpoint(path, tissue, fp):
    import h5py
    with h5py.File(path, "r") as f:
        if f.attrs.get("fingerprint") != fp:
            raise ABInputError(f"checkpoint {path} belongs to another tissue/force field/method; "
                               "delete it or pass another checkpoint path")
        tissue.positions[...] = f["positions"][()]
        state = {"v": f["velocity"][()]}
        for k in ("iteration", "dt", "alpha", "n_pos"):
            state[k] = f.attrs[k].item()
    tissue.invalidate()
    return state


def _blowup_check(stats, fchar, it, method):
    if not np.all(np.isfinite(stats)):
        raise NumericalError(f"{method}: forces became NaN/inf at iteration {it} (coincident or exploding "
                             "agents); use a smaller max_step, remove duplicate agents or reduce initial overlaps")
    if stats[3] > (1e6 * fchar) ** 2:
        raise NumericalError(f"{method}: force blow-up at iteration {it} (max force {np.sqrt(stats[3]):.3g} N "
                             f"> 1e6 x characteristic force); use a smaller max_step or fewer initial overlaps")


def equilibrate(tissue, field, tol=1e-3, max_iterations=20000, method="fire", progress=False,
                checkpoint=None, checkpoint_every=1000, max_step=0.05, fire=None):
    """Relax the mobile axes of the tissue until max_i |F_i| < tol x characteristic force.

    method "fire" (FIRE 2.0, semi-implicit Euler, unit masses) or "overdamped" (steepest
    descent dx = a F, a = min(a_stable, max_step R_min / max|F|)). Both bound the largest
    displacement per step by ``max_step`` x R_min (ISR3D: 0.05 R). ``checkpoint``: path of
    an HDF5 file written atomically every ``checkpoint_every`` iterations and read on
    start (resume). Returns an :class:`EquilibrationReport` (converged, iterations,
    max_force_ratio = max|F| / characteristic force). Raises NumericalError on NaN/blow-up."""
    _check_field(field)
    if method not in ("fire", "overdamped"):
        raise ABInputError(f"equilibrate: method must be 'fire' or 'overdamped', got {method!r}")
    if not (tol > 0 and max_step > 0 and max_iterations >= 0):
        raise ABInputError("equilibrate: tol, max_step must be > 0 and max_iterations >= 0")
    if not np.all(np.isfinite(tissue.positions)):
        raise ABInputError("equilibrate: tissue positions contain NaN/inf; fix the input positions")
    t0 = time.perf_counter()
    _follow_sources(tissue)
    fchar = characteristic_force(field, tissue.radius)
    kchar = characteristic_stiffness(field, tissue.radius)
    rmin = float(tissue.radius.min())
    dmax = max_step * rmin
    mobile = np.ascontiguousarray(tissue.mobile)
    f = np.empty_like(tissue.positions)
    # FIRE parameters (Guenole et al. 2020), time unit: 1/sqrt(z k_char) for unit masses
    tchar = 1.0 / np.sqrt(COORDINATION * kchar)
    p = dict(dt0=0.1 * tchar, dtmax=1.0 * tchar, dtmin=1e-3 * tchar, nmin=5, finc=1.1, fdec=0.5,
             astart=0.1, falpha=0.99)
    p.update(fire or {})
    state = dict(v=np.zeros_like(tissue.positions), iteration=0, dt=p["dt0"], alpha=p["astart"], n_pos=0)
    fp = _fingerprint(tissue, field, method) if checkpoint else None
    resumed = 0
    if checkpoint and os.path.exists(checkpoint):
        state = _load_checkpoint(checkpoint, tissue, fp)
        resumed = int(state["iteration"])
    v = state["v"]
    a_stab = 1.0 / (COORDINATION * kchar)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_iterations, initial=resumed, desc=f"equilibrate ({method})", unit="it")
    it = int(state["iteration"])
    ratio = np.inf
    converged = False
    try:
        while True:
            stats = forces_and_stats(tissue, field, f, v, mobile)
            _blowup_check(stats, fchar, it, method)
            fmax = np.sqrt(stats[3])
            ratio = fmax / fchar
            if ratio < tol:
                converged = True
                break
            if it >= max_iterations:
                break
            if method == "overdamped":
                a = min(a_stab, dmax / fmax)
                ik.axpy_masked(tissue.positions, f, mobile, a)  # --- position update (overdamped) ---
                _follow_sources(tissue)
            else:
                dt = state["dt"]
                reset = not stats[0] > 0
                if not reset:
                    state["n_pos"] += 1
                    if state["n_pos"] > p["nmin"]:
                        state["dt"] = dt = min(dt * p["finc"], p["dtmax"])
                        state["alpha"] *= p["falpha"]
                else:
                    state["n_pos"] = 0
                    state["dt"] = dt = max(dt * p["fdec"], p["dtmin"])
                    state["alpha"] = p["astart"]
                # |v + dt F|^2 from the fused sums (v = 0 after an uphill reset)
                ff = stats[1]
                vv = dt * dt * ff if reset else stats[2] + 2.0 * dt * stats[0] + dt * dt * ff
                ratio_vf = np.sqrt(max(vv, 0.0) / ff) if ff > 0 else 0.0
                # Step cap: |v_new_i| <= (1 - alpha)(max|v| + dt max|F|) + alpha ratio max|F|
                # (max|v| from the force kernel's sums, 0 after a reset). If that bound keeps
                # every step below dmax, update and move are one pass (bit-identical to the
                # two-pass path with scale 1); else the exact max|v_new| sets the scale.
                alpha = state["alpha"]
                vbound = (1.0 - alpha) * ((0.0 if reset else np.sqrt(stats[4])) + dt * fmax) + alpha * ratio_vf * fmax
                # --- position update (the only place where equilibrate moves agents) ---
                if dt * vbound * (1.0 + 1e-9) <= dmax:
                    ik.fire_step(tissue.positions, v, f, mobile, dt, alpha, ratio_vf, reset)
                else:
                    vmax2 = ik.fire_update(tissue.positions, v, f, mobile, dt, alpha, ratio_vf, reset)
                    step = dt * np.sqrt(vmax2)
                    ik.fire_move(tissue.positions, v, mobile, dt, dmax / step if step > dmax else 1.0)
                _follow_sources(tissue)
                # --- end of position update ---
            it += 1
            state["iteration"] = it
            if bar is not None and it % 100 == 0:
                bar.update(100)
                bar.set_postfix(force_ratio=f"{ratio:.2e}")
            if checkpoint and it % checkpoint_every == 0:
                _save_checkpoint(checkpoint, tissue, state, fp)
    finally:
        if bar is not None:
            bar.close()
    if checkpoint:
        _save_checkpoint(checkpoint, tissue, state, fp)
    nl = tissue._nlist
    return EquilibrationReport(converged=converged, iterations=it, max_force_ratio=float(ratio), method=method,
                               characteristic_force_n=float(fchar), neighbour_rebuilds=nl.builds if nl else 0,
                               resumed_from=resumed, wall_s=time.perf_counter() - t0)


@dataclass
class TrajectoryReport:
    substeps: int
    iterations: int
    max_force_ratio: float
    max_step_mm: float
    wall_s: float

    def as_dict(self):
        return asdict(self)

    def __getitem__(self, key):
        return getattr(self, key)


def overdamped_relax(tissue, field, iterations, max_step=0.05, tol=0.0, f=None):
    """Up to ``iterations`` overdamped steps dx = a F on mobile axes with
    a = min(a_stable, max_step R_min / max|F|), stopping early once max|F| < tol x F_char.
    Returns (iterations done, final max|F| / F_char)."""
    fchar = characteristic_force(field, tissue.radius)
    a_stab = 1.0 / (COORDINATION * characteristic_stiffness(field, tissue.radius))
    dmax = max_step * float(tissue.radius.min())
    mobile = np.ascontiguousarray(tissue.mobile)
    f = np.empty_like(tissue.positions) if f is None else f
    n = 0
    while True:
        stats = forces_and_stats(tissue, field, f, f, mobile)  # (F.v, |v|^2 unused)
        _blowup_check(stats, fchar, n, "overdamped")
        fmax = np.sqrt(stats[3])
        if fmax < tol * fchar or n >= iterations or fmax == 0:
            return n, fmax / fchar
        ik.axpy_masked(tissue.positions, f, mobile, min(a_stab, dmax / fmax))
        _follow_sources(tissue)
        n += 1


def follow_trajectory(tissue, field, increment, substeps=4, relax_iterations=50, max_step=0.05, tol=0.0):
    """Carry the agents along one FE load step while they interact (the coupling's driver).

    Scheme (operator splitting of ISR3D's trajectory force): the prescribed displacement
    increment (M,3) mm is split into ``substeps`` equal parts; for each part every agent
    (mobile or not, all axes) is moved by increment/substeps, then up to
    ``relax_iterations`` overdamped steps let the interaction forces act on the mobile
    axes, each step moving no agent more than ``max_step`` x R_min (stopping early when
    max|F| < tol x F_char). ``tissue.reference`` is not changed. Returns a
    :class:`TrajectoryReport`."""
    _check_field(field)
    inc = np.ascontiguousarray(increment, dtype=np.float64)
    if inc.shape != tissue.positions.shape:
        raise ABInputError(f"follow_trajectory: increment must be ({tissue.n_agents},3) mm, got {inc.shape}")
    if not np.all(np.isfinite(inc)):
        raise ABInputError("follow_trajectory: increment contains NaN/inf")
    if int(substeps) < 1 or int(relax_iterations) < 0:
        raise ABInputError("follow_trajectory: substeps must be >= 1 and relax_iterations >= 0")
    if tissue.images is not None:  # images move with their sources' increments
        inc = inc.copy()
        _follow_sources(tissue, inc, displacement=True)
        _follow_sources(tissue)
    t0 = time.perf_counter()
    f = np.empty_like(tissue.positions)
    total = 0
    ratio = np.nan
    # Skin check relative to the prescribed motion: the list's reference positions x0 are
    # carried along with the increment, so only the displacement caused by the interactions
    # counts, and the strain of the increment (its Lipschitz constant at the neighbour
    # scale, times GRADIENT_SAFETY) shrinks the allowed displacement (NeighbourList.limit2).
    nl = neighbour_list(tissue)
    grad = GRADIENT_SAFETY * ik.pair_gradient_bound(tissue.positions, inc, nl.ptr, nl.nbr)
    n_sub = int(substeps)
    for _ in range(n_sub):
        ik.add_all(tissue.positions, inc, 1.0 / n_sub)
        _follow_sources(tissue)
        nl = tissue._nlist
        if nl is not None and nl.x0.shape == inc.shape:
            ik.add_all(nl.x0, inc, 1.0 / n_sub)
            _follow_sources(tissue, nl.x0)
            nl.strain += grad / n_sub
        n, ratio = overdamped_relax(tissue, field, int(relax_iterations), max_step, tol, f)
        total += n
    return TrajectoryReport(substeps=int(substeps), iterations=total, max_force_ratio=float(ratio),
                            max_step_mm=max_step * float(tissue.radius.min()), wall_s=time.perf_counter() - t0)
