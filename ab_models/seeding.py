"""Poisson-disc seeding (Bridson's algorithm, Numba): globally over a domain given by an
inside-test, or per hex cell as in the paper. See ``seeding_kernels`` for the algorithm."""
import math

import numpy as np
from scipy import ndimage

from . import seeding_kernels as sk
from .errors import ABInputError, NumericalError

PACKING = math.pi / math.sqrt(18.0)  # densest sphere packing fraction
BLOCK = 4                             # mask block size in grid cells (a power of two)
BLOCK_SHIFT = 2                       # log2(BLOCK): the kernels index the mask with shifts, not divisions
MAX_CELLS = 2 ** 31 - 1

#: min distance / radius that gives the paper's density (1,767,269 agents of radius
#: 0.015 mm in the 4.5 mm tube 1.26-2.32 mm) with global seeding, k = 30 (measured by
#: multiscale.experiments.ab_seeding_stats; see docs/ab_models.md).
PAPER_DISTANCE_FACTOR = 1.73
#: the same for per-cell seeding on the paper's 8 x 64 x 36 hex tube (independent cells
#: crowd the interfaces: 1.73 r gives +10.8 %; 1.79 r gives 1,775,801 = +0.48 %, 1.80 r
#: -1.19 %; measured with coupling.locate as owner, seed 0).
PER_CELL_DISTANCE_FACTOR = 1.79


def default_min_distance(radius, seeding="global"):
    """Poisson-disc min distance (mm) that reproduces the paper's agent density for agents
    of ``radius`` mm (the density scales as radius^-3), for ``seeding`` "global"
    (seed_poisson_disc: 1.73 r) or "per_cell" (seed_per_cell on a hex mesh of the paper's
    resolution: 1.79 r)."""
    if seeding not in ("global", "per_cell"):
        raise ABInputError(f"default_min_distance: seeding must be 'global' or 'per_cell', got {seeding!r}")
    r = float(radius)
    if not (np.isfinite(r) and r > 0):
        raise ABInputError(f"default_min_distance: radius must be positive (mm), got {radius!r}")
    return (PAPER_DISTANCE_FACTOR if seeding == "global" else PER_CELL_DISTANCE_FACTOR) * r


def _box(lower, upper, min_distance):
    lo = np.asarray(lower, np.float64).reshape(3)
    up = np.asarray(upper, np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(up))):
        raise ABInputError("seeding: box corners must be finite")
    if np.any(up <= lo):
        raise ABInputError(f"seeding: empty box (upper {up} must exceed lower {lo} on every axis)")
    d = float(min_distance)
    if not (np.isfinite(d) and d > 0):
        raise ABInputError(f"seeding: min_distance must be positive (mm), got {min_distance!r}")
    return lo, up, d


def _capacity(extent, d):
    """Upper bound on the number of points at mutual distance >= d in a box of ``extent``."""
    v = np.prod(np.asarray(extent) + d, axis=-1)
    return (np.ceil(1.05 * PACKING * v / (math.pi / 6.0 * d ** 3)) + 16).astype(np.int64)


def _inside(inside, pts):
    ok = np.asarray(inside(pts))
    if ok.shape != (pts.shape[0],):
        raise ABInputError(f"seeding: inside(points) must return a bool array of shape ({pts.shape[0]},), got {ok.shape}")
    return ok.astype(bool)


def seed_poisson_disc(inside, lower, upper, min_distance, seed=0, k=30, return_stats=False):
    """Poisson-disc sample of the domain {x in box : inside(x)} with min distance
    ``min_distance`` (mm), by Bridson's algorithm over the box [lower, upper] (mm).

    ``inside(points (K,3)) -> bool (K,)``; ``inside=None`` means the whole box. The
    algorithm runs on grid blocks of 4 cells (2.3 d) whose corners/centre touch the
    domain (dilated by one block); points are then kept where inside() is True, so domain
    features thinner than about one block may be missed. Deterministic for a seed on any
    thread count. Returns points (M,3) float64 (and a stats dict if ``return_stats``)."""
    lo, up, d = _box(lower, upper, min_distance)
    if d >= np.linalg.norm(up - lo):
        raise ABInputError(f"seeding: min_distance {d} mm does not fit twice in the box (diagonal "
                           f"{np.linalg.norm(up - lo):.3g} mm); use a smaller min_distance or a larger domain")
    h = d / math.sqrt(3.0)
    ext = up - lo
    # slabs along the longest axis: permute axes so that it is axis 0
    perm = np.argsort(-ext, kind="stable")
    inv = np.argsort(perm)
    lo_p, up_p, ext_p = lo[perm], up[perm], ext[perm]
    dims = np.maximum(np.ceil(ext_p / h).astype(np.int64), 1)
    if np.prod(dims.astype(float)) > MAX_CELLS:
        raise ABInputError(f"seeding: min_distance {d} mm is too small for this box ({np.prod(dims.astype(float)):.3g} "
                           "grid cells > 2^31); use a larger min_distance or a smaller domain")
    bdims = (dims + BLOCK - 1) // BLOCK
    if inside is None:
        mask = np.ones(bdims, np.uint8)
    else:
        # evaluate inside() at block corners and centres (original axis order)
        axes = [lo_p[a] + np.arange(bdims[a] + 1) * BLOCK * h for a in range(3)]
        corners = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        centres = np.stack(np.meshgrid(*[ax[:-1] + 0.5 * BLOCK * h for ax in axes], indexing="ij"), -1).reshape(-1, 3)
        cin = _inside(inside, corners[:, inv]).reshape([n + 1 for n in bdims])
        mask = _inside(inside, centres[:, inv]).reshape(bdims)
        for i in (0, 1):
            for j in (0, 1):
                for kk in (0, 1):
                    mask |= cin[i:i + bdims[0], j:j + bdims[1], kk:kk + bdims[2]]
        if not mask.any():
            raise ABInputError("seeding: empty domain (inside() is False everywhere in the box); check the box "
                               "corners and the inside-test")
        mask = ndimage.binary_dilation(mask, np.ones((3, 3, 3), bool)).astype(np.uint8)
    # fixed slab decomposition (independent of thread count)
    width = max(8, int(math.ceil(dims[0] / 64)))
    c0 = np.arange(0, dims[0], width, dtype=np.int64)
    if len(c0) > 1 and dims[0] - c0[-1] < 8:
        c0 = c0[:-1]
    c1 = np.append(c0[1:], dims[0]).astype(np.int64)
    extent = np.stack([np.minimum((c1 - c0) * h, ext_p[0])] + [np.full(len(c0), ext_p[a]) for a in (1, 2)], axis=1)
    # tighten by the allowed volume of each slab (mask), never below 1 block of points
    allowed = np.array([mask[a // BLOCK:(b + BLOCK - 1) // BLOCK].sum() for a, b in zip(c0, c1)], float)
    vol_mask = allowed * (BLOCK * h) ** 3
    caps = np.minimum(_capacity(extent, d),
                      (np.ceil(1.05 * PACKING * (vol_mask * 1.5 + 27 * (BLOCK * h) ** 3) / (math.pi / 6 * d ** 3)) + 64
                       ).astype(np.int64))
    offs = sk.neighbour_offsets()
    for attempt in range(2):
        offsets = np.zeros(len(c0) + 1, np.int64)
        np.cumsum(caps, out=offsets[1:])
        pts, counts = sk.seed_slabs(dims + 4, lo_p, up_p, h, c0, c1, mask, BLOCK_SHIFT, caps, offsets, d, int(k),
                                    np.uint64(seed), offs)
        if np.all(counts >= 0):
            break
        caps = _capacity(extent, d)  # rigorous packing bound
    else:
        raise NumericalError("seeding: point buffer overflow; report this (use another min_distance meanwhile)")
    keep = np.concatenate([np.arange(offsets[s], offsets[s] + counts[s]) for s in range(len(c0))])
    pts = np.ascontiguousarray(pts[keep][:, inv])
    n_box = pts.shape[0]
    if inside is not None:
        pts = np.ascontiguousarray(pts[_inside(inside, pts)])
    if pts.shape[0] == 0:
        raise ABInputError("seeding: no point falls inside the domain; check inside() or use a smaller min_distance")
    if return_stats:
        return pts, {"candidates_in_mask": int(n_box), "slabs": int(len(c0)), "grid_cells": int(np.prod(dims)),
                     "mask_fraction": float(mask.mean())}
    return pts


def seed_per_cell(lower, upper, owner, min_distance, seed=0, k=30):
    """Paper's per-FE-cell seeding: every cell e is Poisson-disc sampled independently in
    its bounding box lower[e]..upper[e] ((E,3) mm) and keeps the points for which
    ``owner(points (K,3)) -> (K,) int64`` (the hex containing each point, -1 outside;
    e.g. coupling.locate) equals e. Points of neighbouring cells are not checked against
    each other (gaps/overlaps at interfaces, removed by equilibration).
    Returns (points (M,3), cell (M,) int64), ordered by cell."""
    lo = np.ascontiguousarray(np.asarray(lower, np.float64).reshape(-1, 3))
    up = np.ascontiguousarray(np.asarray(upper, np.float64).reshape(-1, 3))
    if lo.shape != up.shape or lo.shape[0] == 0:
        raise ABInputError(f"seed_per_cell: lower/upper must both be (E,3) with E >= 1, got {lo.shape}, {up.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(up))) or np.any(up <= lo):
        raise ABInputError("seed_per_cell: every cell box needs finite corners with upper > lower")
    d = float(min_distance)
    if not (np.isfinite(d) and d > 0):
        raise ABInputError(f"seed_per_cell: min_distance must be positive (mm), got {min_distance!r}")
    if d >= np.linalg.norm(up - lo, axis=1).max():
        raise ABInputError(f"seed_per_cell: min_distance {d} mm exceeds every cell's diagonal; use a smaller one")
    ext = up - lo
    ncell = np.prod(np.ceil(ext / (d / math.sqrt(3))), axis=1)
    if ncell.max() > 2 ** 26:
        raise ABInputError("seed_per_cell: min_distance too small for the cell size (> 2^26 grid cells per cell)")
    caps = _capacity(ext, d)
    offsets = np.zeros(len(lo) + 1, np.int64)
    np.cumsum(caps, out=offsets[1:])
    pts, counts = sk.seed_boxes(lo, up, d, int(k), np.uint64(seed), caps, offsets, sk.neighbour_offsets())
    if np.any(counts < 0):
        raise NumericalError("seed_per_cell: point buffer overflow; report this")
    cell = np.repeat(np.arange(len(lo), dtype=np.int64), counts)
    keep = np.concatenate([np.arange(offsets[e], offsets[e] + counts[e]) for e in range(len(lo))]) if len(lo) < 1000 \
        else _ranges(offsets[:-1], counts)
    pts = np.ascontiguousarray(pts[keep])
    own = np.asarray(owner(pts), np.int64)
    if own.shape != (pts.shape[0],):
        raise ABInputError(f"seed_per_cell: owner(points) must return ({pts.shape[0]},) ints, got {own.shape}")
    ok = own == cell
    if not ok.any():
        raise ABInputError("seed_per_cell: no seeded point lies in its own cell; check owner() and the boxes")
    return np.ascontiguousarray(pts[ok]), cell[ok]


def _ranges(starts, counts):
    """Concatenation of arange(s, s + c) for all (s, c)."""
    total = int(counts.sum())
    out = np.ones(total, np.int64)
    pos = np.cumsum(counts)[:-1]
    keep = counts > 0
    first = np.concatenate([[0], pos])
    out[first[keep][0]] = starts[keep][0]
    s = starts[keep]
    c = counts[keep]
    f = first[keep]
    out[f[1:]] = s[1:] - (s[:-1] + c[:-1] - 1)
    return np.cumsum(out)
