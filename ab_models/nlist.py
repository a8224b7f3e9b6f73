"""The tissue neighbour list object passed to the force evaluation.

A ``NeighbourList`` holds, for every agent, its bonds followed by every non-bonded agent
within r_i + r_j + skin (``neighbours.tissue_neighbour_list``), and the positions it was
built at. It stays valid while no agent has moved more than ``limit2()`` away from them;
the integrators check that in the force pass and rebuild it in place. A caller that keeps
one across calls (``tissue_forces``, ``equilibrate``, ``follow_trajectory``, ... all take
``nlist=``) saves the rebuilds; without one each call builds its own.
"""
import weakref

import numpy as np

from . import integrate_kernels as ik
from . import sell
from .errors import ABInputError
from .neighbours import tissue_neighbour_list

SKIN_FACTOR = 1.0  # default skin = SKIN_FACTOR x R_min: candidates within r_i + r_j + R_min (= 3r: with bond cutoff 1.5 all of them are bonded at creation, so a larger skin costs no entries and saves rebuilds)


class NeighbourList:
    """Neighbour list of a tissue (module docstring).

    ``NeighbourList(tissue, skin=None)``: skin in mm (default ``SKIN_FACTOR`` x the
    smallest radius). Attributes: ptr (M+1,) int64 and nbr (E,) int32 (row i = the bonds of
    i in bond-CSR order, then its non-bonded neighbours); x0 (M,3) mm the positions of the
    last build (carried along by a prescribed motion, ``carry``); strain the Lipschitz bound
    of that motion since the build; builds the number of builds so far."""

    def __init__(self, tissue, skin=None):
        skin = SKIN_FACTOR * float(tissue.radius.min()) if skin is None else float(skin)
        if not (np.isfinite(skin) and skin > 0):
            raise ABInputError(f"NeighbourList: skin must be a positive length in mm, got {skin!r}")
        self.skin = skin
        self.builds = 0
        self.rebuild(tissue)

    def rebuild(self, tissue):
        """Build the list at the tissue's current positions."""
        t = tissue
        ptr, nbr, _ = tissue_neighbour_list(t.positions, t.radius, self.skin, t.bond_ptr, t.bond_nbr)
        self._adopt(t, ptr, nbr, t.positions.copy())
        self.strain = 0.0
        self.builds += 1

    def restore(self, tissue, ptr, nbr, x0, strain, builds):
        """Take over a saved list (``ab_models.checkpoint``): the arrays and counters of an
        earlier list of this tissue, valid for its current state. The forces then sum
        their pairs in the saved order, as the list that was saved would have."""
        self._adopt(tissue, np.asarray(ptr, np.int64), np.asarray(nbr, np.int32), np.array(x0, np.float64))
        self.strain, self.builds = float(strain), int(builds)

    def _adopt(self, t, ptr, nbr, x0):
        """Make (ptr, nbr, x0) the list of tissue ``t`` in its current state."""
        self.ptr, self.nbr, self.x0 = ptr, nbr, x0
        self.n_layers = t.n_layers
        self.uniform = bool(t.radius.min() == t.radius.max())
        self.rmax = float(t.radius.max())
        self._tissue = weakref.ref(t)
        self._version = t.version
        self._sell = {}        # entry_rest -> sell.SellList, built on first use (sell_list)
        self._volumetric = None  # (M,10) work array of the volumetric terms

    def matches(self, tissue):
        """True if the list was built for this tissue (same object, agent count, and no
        ``Tissue.invalidate`` since)."""
        return (self._tissue() is tissue and self._version == tissue.version
                and self.x0.shape == tissue.positions.shape)

    def ensure(self, tissue):
        """Rebuild if the list does not belong to the tissue's current state (``matches``)."""
        if not self.matches(tissue):
            self.rebuild(tissue)

    def update(self, tissue):
        """Rebuild if needed (``ensure``) or if some agent moved farther than ``limit2()``
        allows; returns True if the list was rebuilt."""
        if self.matches(tissue) and ik.max_displacement2(tissue.positions, self.x0) <= self.limit2():
            return False
        self.rebuild(tissue)
        return True

    def limit2(self):
        """Squared largest displacement (mm^2, relative to x0) that keeps the list valid.

        A pair missing from the list had d0 >= r_i + r_j + skin at the build. If x0 was
        carried along by a prescribed motion g with |g_i - g_j| <= strain |x0_i - x0_j|
        (``carry``) and no agent moved more than u away from x0 + g, then
        d >= (r_i + r_j + skin)(1 - strain) - 2 u >= r_i + r_j as long as
        u <= (skin - strain (2 r_max + skin)) / 2. Without prescribed motion (strain 0)
        this is the usual skin/2; a negative limit forces a rebuild."""
        lim = 0.5 * (self.skin - self.strain * (2.0 * self.rmax + self.skin))
        return lim * lim if lim > 0.0 else -1.0

    def carry(self, tissue, increment, fraction, strain):
        """Move x0 by ``fraction`` x the prescribed displacement ``increment`` (M,3) mm
        (mirror images follow their sources) and add the Lipschitz bound ``strain`` of
        that motion to ``self.strain``."""
        ik.add_all(self.x0, increment, fraction)
        if tissue.images is not None:
            tissue.images.apply(self.x0)
        self.strain += strain

    def sell_list(self, tissue, entry_rest):
        """SELL copy of this list (``ab_models.sell``), with the bond rest lengths if
        ``entry_rest``; built on first use and kept until the list is rebuilt."""
        sl = self._sell.get(entry_rest)
        if sl is None:
            sl = sell.sell_layout(self.ptr, self.nbr, tissue.bond_ptr, tissue.bond_rest if entry_rest else None)
            self._sell[entry_rest] = sl
        return sl

    def volumetric_work(self, m):
        """An (m,10) float64 work array for the volumetric terms, kept with the list."""
        if self._volumetric is None or self._volumetric.shape[0] != m:
            self._volumetric = np.empty((m, 10))
        return self._volumetric

    @property
    def n_entries(self):
        return int(self.ptr[-1])


def list_for(tissue, nlist, displacement_check=True):
    """(the list to use, its build count before this call): ``nlist`` made valid for the
    tissue (``update``; without ``displacement_check`` only ``ensure``, for loops whose
    force pass checks the displacement itself), or a new list if None (counted as one
    build of this call)."""
    if nlist is None:
        nl = NeighbourList(tissue)
        return nl, 0
    if not isinstance(nlist, NeighbourList):
        raise ABInputError(f"nlist must be an ab_models.NeighbourList or None, got {type(nlist).__name__}")
    builds = nlist.builds
    if displacement_check:
        nlist.update(tissue)
    else:
        nlist.ensure(tissue)
    return nlist, builds
