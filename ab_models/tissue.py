"""The agent tissue: structure of arrays, bonds in CSR, space-filling-curve order, I/O."""
import math
from dataclasses import dataclass, field

import h5py
import numpy as np
from numba import njit, prange

from .bonds import check_positions, check_radii
from .errors import ABInputError
from .interactions import HERTZ_RATIO_MAX
from .neighbours import bond_csr, csr_to_pairs

FORMAT_VERSION = 1


@dataclass
class Tissue:
    """Agent state (structure of arrays, mm).

    * positions (M,3) float64: current centres; reference (M,3): centres at creation.
    * radius (M,) float64; layer (M,) int8 layer id (row of ForceField.coefficients).
    * mobile (M,3) bool: False fixes that axis of that agent.
    * bonds as CSR over both directions: bond_ptr (M+1,) int64, bond_nbr (2K,) int64,
      bond_rest (2K,) float64 rest length (mm).
    * order (M,) int64: tissue agent i is input point order[i] (space-filling-curve sort).
    * images None or an ``ab_models.symmetry.Images``: agents n_real..M-1 are mirror images
      of real agents across symmetry planes (immobile; positions follow their sources).
    * version: incremented by ``invalidate``; a ``NeighbourList`` built before is rebuilt
      on its next use.
    """
    positions: np.ndarray
    reference: np.ndarray
    radius: np.ndarray
    layer: np.ndarray
    mobile: np.ndarray
    bond_ptr: np.ndarray
    bond_nbr: np.ndarray
    bond_rest: np.ndarray
    order: np.ndarray
    images: object = field(default=None, repr=False, compare=False)
    version: int = field(default=0, repr=False, compare=False)

    @property
    def n_agents(self):
        return int(self.positions.shape[0])

    @property
    def n_real(self):
        """Agents that are not mirror images (all of them without images)."""
        return self.n_agents if self.images is None else int(self.images.n_real)

    @property
    def n_bonds(self):
        return int(self.bond_nbr.shape[0] // 2)

    @property
    def n_layers(self):
        return int(self.layer.max()) + 1 if self.n_agents else 1

    def bonds(self):
        """(K,2) int64 bond pairs, i < j."""
        return csr_to_pairs(self.bond_ptr, self.bond_nbr)

    def bond_rest_pairs(self):
        """Rest lengths (K,) mm in the order of ``bonds()``."""
        m = self.n_agents
        src = np.repeat(np.arange(m, dtype=np.int64), np.diff(self.bond_ptr))
        return self.bond_rest[src < self.bond_nbr]

    def invalidate(self):
        """Mark every neighbour list of this tissue as outdated (call after editing
        positions, bonds or rest lengths by hand): each is rebuilt on its next use."""
        self.version += 1


@njit(cache=True, inline="always")
def _spread(v):
    v = v & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


@njit(cache=True, parallel=True)
def _morton_codes(p, lo, cell):
    m = p.shape[0]
    code = np.empty(m, np.uint64)
    top = np.uint64(2 ** 21 - 1)
    for i in prange(m):
        c = np.uint64(0)
        for a in range(3):
            q = np.uint64(math.floor((p[i, a] - lo[a]) / cell))
            if q > top:
                q = top
            c |= _spread(q) << np.uint64(a)
        code[i] = c
    return code


def morton_order(positions, cell):
    """Permutation sorting points along a Morton (Z-order) curve of cubic cells of size
    ``cell`` mm (21 bits per axis)."""
    if positions.shape[0] == 0:
        return np.zeros(0, np.int64)
    p = np.ascontiguousarray(positions, np.float64)
    code = _morton_codes(p, p.min(axis=0), float(cell))
    return np.argsort(code, kind="stable").astype(np.int64)


def make_tissue(positions, radius, layer=None, cutoff=1.2, rest_length="contact", mobile=None):
    """Build a tissue from agent centres.

    positions (M,3) mm; radius scalar or (M,) mm; layer None (all 0) or (M,) ints;
    cutoff: bonds to neighbours with d < cutoff (R_i + R_j); rest_length "contact"
    (R_i + R_j, paper) or "initial" (the bond's length at creation, ISR3D); mobile None
    (all free) or (M,3) bool. Agents are reordered along a Morton curve (``Tissue.order``)."""
    p = check_positions(positions)
    m = p.shape[0]
    if m == 0:
        raise ABInputError("make_tissue: no agents (empty domain?); seed a non-empty domain")
    r = check_radii(radius, m, "radius")
    if rest_length not in ("contact", "initial"):
        raise ABInputError(f"make_tissue: rest_length must be 'contact' or 'initial', got {rest_length!r}")
    lay = np.zeros(m, np.int8) if layer is None else np.asarray(layer)
    if lay.shape != (m,) or (m and (lay.min() < 0 or lay.max() > 127)):
        raise ABInputError(f"make_tissue: layer must be (M,) ids in 0..127, got shape {lay.shape}")
    mob = np.ones((m, 3), bool) if mobile is None else np.asarray(mobile, bool)
    if mob.shape != (m, 3):
        raise ABInputError(f"make_tissue: mobile must be (M,3) bool, got {mob.shape}")
    if r.max() > HERTZ_RATIO_MAX * r.min():
        raise ABInputError(f"make_tissue: radius ratio {r.max() / r.min():.4g} > {HERTZ_RATIO_MAX:.4f}: the Hertz "
                           "formula (paper eq. 1) has a pole inside the overlap range of such pairs (a = 3 pi R / 4); "
                           "use radius ratios <= 3.24")
    order = morton_order(p, 2.0 * float(np.mean(r)))
    p = np.ascontiguousarray(p[order])
    r = np.ascontiguousarray(r[order])
    lay = np.ascontiguousarray(lay[order].astype(np.int8))
    mob = np.ascontiguousarray(mob[order])
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ABInputError(f"build_bonds: cutoff must be positive (multiple of R_i + R_j), got {cutoff!r}")
    # bond CSR over both directions straight from a Numba cell list (rows sorted by neighbour)
    ptr, nbr, blen, contact = bond_csr(p, r, float(cutoff))
    # coincident agents are always bonded (d = 0 < cutoff (R_i + R_j)): check the bonds
    zero = np.flatnonzero(blen == 0)
    if len(zero):
        src = np.repeat(np.arange(m, dtype=np.int64), np.diff(ptr))
        zero = zero[src[zero] < nbr[zero]]
        k = zero[:5]
        raise ABInputError(f"make_tissue: coincident agents (zero distance), {len(zero)} pair(s), e.g. input points "
                           + ", ".join(f"{order[a]} and {order[b]}" for a, b in zip(src[k], nbr[k]))
                           + "; remove the duplicates")
    rest2 = contact if rest_length == "contact" else blen
    return Tissue(positions=p, reference=p.copy(), radius=r, layer=lay, mobile=mob, bond_ptr=ptr,
                  bond_nbr=nbr, bond_rest=np.ascontiguousarray(rest2, np.float64), order=order)


_FIELDS = ("positions", "reference", "radius", "layer", "mobile", "bond_ptr", "bond_nbr", "bond_rest", "order")


def save_tissue(path, tissue, attrs=None):
    """Write the tissue to HDF5 at ``path``: one dataset per field under /tissue (with
    HDF5's fletcher32 checksum), units in attributes; ``attrs`` extra file attributes
    (str/number)."""
    with h5py.File(path, "w") as f:
        g = f.create_group("tissue")
        for name in _FIELDS:  # fletcher32: HDF5 verifies each chunk when it is read
            value = np.asarray(getattr(tissue, name))
            g.create_dataset(name, data=value, fletcher32=value.size > 0)
        g.attrs["length_unit"] = "mm"
        f.attrs["format"] = "ab_models.tissue"
        f.attrs["version"] = FORMAT_VERSION
        for k, v in (attrs or {}).items():
            f.attrs[k] = v


def load_tissue(path):
    """Read a tissue written by :func:`save_tissue`."""
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ABInputError(f"load_tissue: cannot open {path}: {exc}") from None
    with f:
        if f.attrs.get("format") != "ab_models.tissue":
            raise ABInputError(f"load_tissue: {path} is not an ab_models tissue file")
        g = f["tissue"]
        try:
            data = {name: g[name][()] for name in _FIELDS}
        except (OSError, KeyError) as exc:
            raise ABInputError(f"load_tissue: {path} is damaged ({exc})") from None
    return Tissue(**data)


def write_vtp(path, tissue, point_data=None):
    """Write agents as VTK PolyData (.vtp) to ``path`` with point data: radius, layer and
    every entry of ``point_data`` (name -> (M,) or (M,3) array; (M,3,3) tensors are
    flattened to 9 components)."""
    import pyvista as pv  # optional and slow to import: only for this writer
    m = tissue.n_agents
    poly = pv.PolyData(np.asarray(tissue.positions, np.float64))
    poly.point_data["radius"] = tissue.radius
    poly.point_data["layer"] = tissue.layer.astype(np.int32)
    for name, value in (point_data or {}).items():
        v = np.asarray(value)
        if v.shape[0] != m:
            raise ABInputError(f"write_vtp: point data {name!r} has {v.shape[0]} rows, expected {m}")
        if v.dtype == bool:
            v = v.astype(np.uint8)
        poly.point_data[name] = v.reshape(m, -1) if v.ndim > 2 else v
    poly.save(str(path))
