"""Force evaluation of a tissue: the one kernel dispatch, the integrators' sums, the
public ``tissue_forces`` and ``tissue_virial_stress``."""
from typing import NamedTuple

import numpy as np

from . import kernels, sell, volumetric
from .errors import ABInputError
from .forcefield import ForceField
from .interactions import _volume
from .nlist import list_for

NO_VOLUMETRIC = np.zeros((1, 10))  # the kernels' q argument when the field has no volumetric term


class ForceStats(NamedTuple):
    """The integrators' sums over the mobile axes of a force pass (forces F in N,
    velocities v): sum F.v, sum |F|^2, sum |v|^2, max_i |F_i|^2, max_i |x_i - x0_i|^2 (mm^2,
    all axes, x0 the neighbour list's build positions), max_i |v_i|^2."""
    f_dot_v: float
    f_sq: float
    v_sq: float
    max_f_sq: float
    max_disp_sq: float
    max_v_sq: float

    def finite(self):
        """True if every sum but the displacement is finite (the blow-up check)."""
        return bool(np.all(np.isfinite([self.f_dot_v, self.f_sq, self.v_sq, self.max_f_sq, self.max_v_sq])))


def check_field(field):
    if not isinstance(field, ForceField):
        raise ABInputError(f"expected an ab_models.ForceField, got {type(field).__name__}")


def volumetric_terms(tissue, field, nl, sl=None):
    """(M,10) per-agent terms of the volumetric energy (``volumetric.agent_terms``) at the
    current positions in ``nl``'s work array, or a dummy (1,10) array if the field has none;
    from the SELL layout sl (``sell.volumetric_terms_sell``) if given, else from the bond CSR;
    each agent's rows for its layer's K when the field has one K per layer."""
    if not field.volumetric:
        return NO_VOLUMETRIC
    q = nl.volumetric_work(tissue.n_agents)
    if sl is None:
        volumetric.agent_terms(tissue.positions, tissue.reference, tissue.bond_ptr, tissue.bond_nbr,
                               field.volume_modulus, field.agent_volume, tissue.images, out=q)
    else:
        sell.volumetric_terms_sell(np.ascontiguousarray(tissue.positions), np.ascontiguousarray(tissue.reference),
                                   sl.sptr, sl.snbr, sl.agent, sl.lanes,
                                   float(field.volume_modulus) * float(field.agent_volume), volumetric.SPAN_MIN, q)
        volumetric.mirror_image_terms(q, tissue.images)
    if field.layer_volume_moduli is not None:
        # the rows are linear in K: computed with the largest K, each scaled to its layer's
        # (images carry their sources' layers, so they stay their mirrored copies)
        q *= (field.layer_volume_moduli / field.volume_modulus)[tissue.layer][:, None]
    return q


def _forces_sell(tissue, field, nl, table, out, stats, v, mobile, part):
    """The SELL case of evaluate_forces (the kernels take C-contiguous arrays: copies otherwise)."""
    sl = nl.sell_list(tissue, not field.contact_rest)
    rest = 2.0 * float(tissue.radius[0]) if field.contact_rest else sl.srest
    q, ref = (volumetric_terms(tissue, field, nl, sl), tissue.reference) if field.volumetric else (None, None)
    res = out if out.flags.c_contiguous else np.empty_like(out, order="C")
    sell.forces_sell(np.ascontiguousarray(tissue.positions), tissue.radius, sl.sptr, sl.snbr, rest, sl.agent,
                     sl.window, sl.lanes, table, field.B, field.compress, stats, v, mobile, nl.x0, q,
                     None if ref is None else np.ascontiguousarray(ref), res, part)
    if res is not out:
        out[:] = res


def evaluate_forces(tissue, field, nl, out, velocity=None, mobile=None):
    """Forces (M,3) N into ``out`` with the kernel for the case -- the one place where a
    kernel variant is chosen:

    * one radius for all agents and one coefficient set (the paper's tissue): the SELL
      kernels ``sell.forces_sell`` (and ``sell.volumetric_terms_sell`` with the
      volumetric term);
    * anything else (unequal radii, several layers): ``kernels.forces_nl``;
    * (the virial stress always runs ``kernels.virial_nl``, see ``tissue_virial_stress``.)

    ``nl`` a valid ``NeighbourList`` of the tissue. With ``velocity`` (M,3) and ``mobile``
    (M,3) bool, returns the integrators' sums as a :class:`ForceStats`; else None."""
    stats = velocity is not None
    v = velocity if stats else out
    mob = mobile if stats else tissue.mobile
    table = field.pair_table(nl.n_layers)
    part = np.zeros((kernels.NCHUNK, 6))
    if nl.uniform and table.shape[0] == 1:
        _forces_sell(tissue, field, nl, table, out, stats, v, mob, part)
    else:
        kernels.forces_nl(pos=tissue.positions, rad=tissue.radius, ptr=nl.ptr, nbr=nl.nbr, bptr=tissue.bond_ptr,
                          brest=tissue.bond_rest, layer=tissue.layer, coef=table, nlay=int(nl.n_layers), b=field.B,
                          contact_rest=field.contact_rest, compress=field.compress, vol=field.volumetric,
                          q=volumetric_terms(tissue, field, nl), ref=tissue.reference, uniform=nl.uniform,
                          stats=stats, v=v, mobile=mob, x0=nl.x0, out=out, part=part)
    return ForceStats(*(float(x) for x in kernels.reduce_parts(part))) if stats else None


def forces_and_stats(tissue, field, nl, out, velocity, mobile, moved=None):
    """Forces into ``out`` and their :class:`ForceStats` in one pass over the neighbour
    list ``nl``; the list's displacement check is fused in (if some agent moved farther than
    ``nl.limit2()`` allows, the list is rebuilt and the forces recomputed).

    ``moved``: an upper bound (mm) of max_i |x_i - x0_i| at the current positions (the
    previous pass's ``sqrt(max_disp_sq)`` plus the largest displacement of the step since),
    or None. If it does not rule out a rebuild, the exact displacement check runs first and
    a list that is out of date is rebuilt before the force pass (the same list and forces
    as the check after the pass, without a force pass on the outdated list)."""
    nl.ensure(tissue)
    if moved is not None and not moved * moved <= nl.limit2():
        nl.update(tissue)
    st = evaluate_forces(tissue, field, nl, out, velocity, mobile)
    if not st.max_disp_sq <= nl.limit2():
        nl.rebuild(tissue)
        st = evaluate_forces(tissue, field, nl, out, velocity, mobile)
    return st


def tissue_forces(tissue, field, nlist=None, out=None):
    """Interaction forces (M,3) in N on every agent (all axes; masks are applied by the
    integrators): Hertz repulsion between all overlapping agents plus bonds (plus the
    volumetric term). ``nlist``: a ``NeighbourList`` to use (rebuilt if outdated), or None
    to build one for this call; ``out``: an (M,3) array to write into."""
    check_field(field)
    nl, _ = list_for(tissue, nlist)
    if out is None:
        out = np.empty_like(tissue.positions)
    evaluate_forces(tissue, field, nl, out)
    return out


def tissue_virial_stress(tissue, field, volume=None, nlist=None):
    """Per-agent virial stress (M,3,3) MPa, tension positive (``kernels.virial_nl``);
    volume None = sphere volume 4/3 pi R^3 (paper eq. 4), else a scalar or (M,) tissue
    volume per agent (mm^3); ``nlist`` as in :func:`tissue_forces`."""
    check_field(field)
    nl, _ = list_for(tissue, nlist)
    out = np.empty((tissue.n_agents, 3, 3))
    kernels.virial_nl(pos=tissue.positions, rad=tissue.radius, ptr=nl.ptr, nbr=nl.nbr, bptr=tissue.bond_ptr,
                      brest=tissue.bond_rest, layer=tissue.layer, coef=field.pair_table(nl.n_layers),
                      nlay=int(nl.n_layers), b=field.B, contact_rest=field.contact_rest, compress=field.compress,
                      vol=field.volumetric, q=volumetric_terms(tissue, field, nl),
                      volume=_volume(volume, tissue.radius), out=out)
    return out
