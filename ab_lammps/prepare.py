"""A LAMMPS system from an ab_models Tissue and ForceField: data file, tables, style commands.

What is converted (units lj = mm, N, N mm):

* agents -> atoms (atom_style bond), atom id = tissue index + 1, atom type = radius class;
* Hertz repulsion (paper eq. 1, ``ab_models.reference.hertz_force_np``) between every
  overlapping pair, bonded or not (``special_bonds lj/coul 1 1 1``, set by the worker before
  read_data: the default weights 0 make read_data build 1-3 and 1-4 lists, 1.4 GB for 122k
  agents) -> ``pair_style table
  linear``, one table per pair of radius classes, evenly spaced in r^2 from 0.3 s to the
  contact distance s = R_a + R_b (the pair cut-off);
* polynomial bonds (paper eq. 2, ``reference.bond_force_np``) -> ``bond_style table
  linear``, one table per bond type; a bond type is a (layer pair, radius class pair,
  rest-length class) present in the tissue. "contact" rest length: the rest length is
  R_a + R_b of the classes (one rest class); "initial": the per-bond rest length ratio
  L / (R_i + R_j) is classed (``rest_classes``). Both compression modes ("none": zero force
  below the rest length, "odd"). The rest length is a node of every bond table, so the
  tension-only kink is interpolated exactly.

Classing: a quantity with at most K distinct values is represented exactly (its values are
the classes); else it is binned into K geometric classes (class value = the bin's
geometric centre). ``classing_error`` measures the force error this commits against the
exact per-pair forces.

The volumetric many-body term (ForceField.volume_modulus > 0, ``ab_models.volumetric``) is
no LAMMPS style: its inputs (reference positions, bond CSR, K V per agent) go to agents.h5
and the worker adds its forces by ``fix external`` (``worker.Volumetric``); the ghost
cut-off then covers 2.5 x the longest bond. Not converted: mirror images (Tissue.images),
refused with ABInputError.
"""
import json
import os
from dataclasses import dataclass, asdict

import h5py
import numpy as np

from ab_models.errors import ABInputError
from ab_models.fire import time_unit
from ab_models.forcefield import ForceField, characteristic_force
from ab_models.reference import bond_force_np, hertz_force_np

#: bond tables span strains x = (d - L)/L in [BOND_STRAIN_LO, BOND_STRAIN_HI]; a bond outside
#: stops LAMMPS ("Bond length < table inner cutoff")
BOND_STRAIN_LO = -0.6
BOND_STRAIN_HI = 1.0
#: pair tables start at PAIR_INNER x contact distance by default (closer pairs stop LAMMPS;
#: ``Classing.pair_inner``)
PAIR_INNER = 0.3
FORMAT = "ab_lammps.system"


@dataclass
class Classing:
    """How the tissue was classed: max classes per quantity, table points, and where the
    pair tables start (x the contact distance; seeded tissues hold closer pairs)."""
    radius_classes: int = 16
    rest_classes: int = 64
    pair_points: int = 20001
    bond_points: int = 16001
    pair_inner: float = PAIR_INNER


def classes(values, k, rtol=1e-9):
    """(index (N,) int64, class values (C,) float64) of positive ``values`` (N,): exact when
    they take at most ``k`` distinct values (values within a relative ``rtol`` of each other
    count as one, their mean the class value: lattice distances differ in the last bits),
    else ``k`` geometric bins over [min, max] with the bins' geometric centres (empty bins
    dropped)."""
    v = np.asarray(values, np.float64)
    u, inv = np.unique(v, return_inverse=True)
    group = np.concatenate([[0], np.cumsum(u[1:] > u[:-1] * (1.0 + rtol))]) if len(u) else np.zeros(0, np.int64)
    if len(u) == 0 or group[-1] < k:
        g = group[inv]
        return g.astype(np.int64), np.bincount(g, weights=v) / np.bincount(g)
    lo, hi = float(u[0]), float(u[-1])
    b = np.minimum((np.log(v / lo) / np.log(hi / lo) * k).astype(np.int64), k - 1)
    centres = lo * (hi / lo) ** ((np.arange(k) + 0.5) / k)
    used, idx = np.unique(b, return_inverse=True)
    return idx.astype(np.int64), centres[used]


def _check(tissue, field, classing):
    if not isinstance(field, ForceField):
        raise ABInputError(f"ab_lammps: expected an ab_models.ForceField, got {type(field).__name__}")
    if tissue.images is not None:
        raise ABInputError("ab_lammps: tissues with mirror images (symmetry planes) are not supported by the LAMMPS "
                           "backend; build the full tissue or use the numba backend")
    if (classing.bond_points - 1) % 8 or classing.bond_points < 81:
        raise ABInputError(f"ab_lammps: bond_points must be 8 n + 1 >= 81 (rest length on a node), "
                           f"got {classing.bond_points}")
    if classing.pair_points < 101 or classing.radius_classes < 1 or classing.rest_classes < 1:
        raise ABInputError("ab_lammps: pair_points >= 101 and radius_classes, rest_classes >= 1 required")
    if not 0.0 < classing.pair_inner < 1.0:
        raise ABInputError(f"ab_lammps: pair_inner must be in (0, 1) x the contact distance, got {classing.pair_inner!r}")


def bond_classes(tissue, field, classing):
    """Per bond (K bonds of ``tissue.bonds()``): (pairs (K,2), bond type (K,) 0-based,
    table rows: layer-pair coefficient row (B,), class contact distance s (B,) mm, class rest
    length L (B,) mm) and per atom (type (M,) 0-based, class radius (T,) mm)."""
    atype, rclass = classes(tissue.radius, classing.radius_classes)
    pairs = tissue.bonds()
    i, j = pairs[:, 0], pairs[:, 1]
    nl = tissue.n_layers
    la, lb = tissue.layer[i].astype(np.int64), tissue.layer[j].astype(np.int64)
    row = np.minimum(la, lb) * nl + np.maximum(la, lb)
    ta, tb = np.minimum(atype[i], atype[j]), np.maximum(atype[i], atype[j])
    if field.contact_rest:
        q_idx, q_cls = np.zeros(len(pairs), np.int64), np.ones(1)
    else:
        q_idx, q_cls = classes(tissue.bond_rest_pairs() / (tissue.radius[i] + tissue.radius[j]),
                               classing.rest_classes)
    nt = len(rclass)
    key = (row * nt + ta) * nt + tb
    key = key * len(q_cls) + q_idx
    ukey, btype = np.unique(key, return_inverse=True)
    q_of = ukey % len(q_cls)
    rest_pair = ukey // len(q_cls)
    tb_of = rest_pair % nt
    ta_of = (rest_pair // nt) % nt
    row_of = rest_pair // (nt * nt)
    s_of = rclass[ta_of] + rclass[tb_of]
    return pairs, btype.astype(np.int64), row_of, s_of, s_of * q_cls[q_of], atype, rclass


def hertz_energy(d, r1, r2, b, n=48):
    """Pair energy (N mm) of eq. 1, int_d^{s} F, vectorised over d (N,) by Gauss-Legendre in
    u = sqrt(s - x) (smooth integrand); r1, r2 scalars (mm)."""
    x, w = np.polynomial.legendre.leggauss(n)
    s = r1 + r2
    umax = np.sqrt(np.clip(s - np.asarray(d, float), 0.0, None))[:, None]
    u = 0.5 * umax * (x[None, :] + 1.0)
    f = hertz_force_np(s - u * u, r1, r2, b)
    return 0.5 * umax[:, 0] * np.sum(w[None, :] * f * 2.0 * u, axis=1)


def pair_table_grid(s, n, inner=PAIR_INNER):
    """Distances (n,) mm of a pair table: evenly spaced in r^2 from (inner s)^2 to s^2."""
    return np.sqrt(np.linspace((inner * s) ** 2, s * s, n))


def bond_table_grid(rest, n):
    """Distances (n,) mm of a bond table: rest (1 + x), x evenly spaced over
    [BOND_STRAIN_LO, BOND_STRAIN_HI] (x = 0 a node when n = 8 k + 1)."""
    return rest * (1.0 + np.linspace(BOND_STRAIN_LO, BOND_STRAIN_HI, n))


def bond_energy(d, rest, s, coef, compress):
    """Bond energy (N mm) of eq. 2 at distances d (N,) for one bond type (rest, s mm; coef (6,))."""
    x = (np.asarray(d, float) - rest) / rest
    if not compress:
        x = np.clip(x, 0.0, None)
    xa = np.abs(x)
    return s * s * rest * sum(coef[k] * xa ** (k + 2) / (k + 2) for k in range(6))


def _write_table(fh, key, r, e, f, style):
    fh.write(f"\n{key}\n{style}\n\n")
    fh.writelines(f"{k + 1} {r[k]:.17g} {e[k]:.17g} {f[k]:.17g}\n" for k in range(len(r)))


def prepare_system(tissue, field, out_dir, classing=None):
    """Write the LAMMPS system of ``tissue`` (an ab_models Tissue) under ``field`` into
    ``out_dir`` (created): ``system.data`` (atoms, bonds), ``tables/`` (one file per pair and
    bond table),
    ``system.in`` (the style commands, run after ``special_bonds lj/coul 1.0 1.0 1.0`` and
    read_data), ``agents.h5`` (mobile (M,3)
    bool, radius (M,) mm) and ``system.json`` (counts, classes, characteristic force N,
    fire_dt0: ab_models' first FIRE time step, 0.1 ``ab_models.fire.time_unit``, for mass 1).
    Returns the metadata dict of system.json."""
    classing = classing or Classing()
    _check(tissue, field, classing)
    os.makedirs(out_dir, exist_ok=True)
    pairs, btype, row_of, s_of, rest_of, atype, rclass = bond_classes(tissue, field, classing)
    coef = field.pair_table(tissue.n_layers)
    m = tissue.n_agents
    p = tissue.positions
    lo, hi = p.min(axis=0), p.max(axis=0)
    pad = 4.0 * float(rclass.max())
    nt, nb = len(rclass), len(s_of)
    with open(os.path.join(out_dir, "system.data"), "w") as fh:
        fh.write(f"{FORMAT}: agents of an ab_models tissue (mm, N)\n\n{m} atoms\n{len(pairs)} bonds\n"
                 f"{nt} atom types\n{max(nb, 1)} bond types\n\n")
        for a, name in enumerate("xyz"):
            fh.write(f"{lo[a] - pad:.17g} {hi[a] + pad:.17g} {name}lo {name}hi\n")
        fh.write("\nMasses\n\n" + "".join(f"{t + 1} 1.0\n" for t in range(nt)))
        fh.write("\nAtoms # bond\n\n")
        fh.writelines(f"{k + 1} 1 {atype[k] + 1} {p[k, 0]:.17g} {p[k, 1]:.17g} {p[k, 2]:.17g}\n" for k in range(m))
        if len(pairs):
            fh.write("\nBonds\n\n")
            fh.writelines(f"{k + 1} {btype[k] + 1} {pairs[k, 0] + 1} {pairs[k, 1] + 1}\n" for k in range(len(pairs)))
    # one file per table: LAMMPS reads a table's file from its start for every pair_coeff /
    # bond_coeff, so one file of K tables would be read K times
    os.makedirs(os.path.join(out_dir, "tables"), exist_ok=True)
    cmds = [f"pair_style table linear {classing.pair_points}"]
    for a in range(nt):
        for b in range(a, nt):
            s = rclass[a] + rclass[b]
            r = pair_table_grid(s, classing.pair_points, classing.pair_inner)
            f = hertz_force_np(r, rclass[a], rclass[b], field.B)
            f[-1] = 0.0
            e = hertz_energy(r, rclass[a], rclass[b], field.B)
            name = f"tables/hertz_{a + 1}_{b + 1}.table"
            with open(os.path.join(out_dir, name), "w") as fh:
                fh.write(f"# {FORMAT}: Hertz repulsion (paper eq. 1), B = {field.B!r} MPa, radius classes "
                         f"{a + 1} {b + 1}\n")
                _write_table(fh, f"HERTZ_{a + 1}_{b + 1}", r, e, f,
                             f"N {classing.pair_points} RSQ {r[0]:.17g} {r[-1]:.17g}")
            cmds.append(f"pair_coeff {a + 1} {b + 1} {name} HERTZ_{a + 1}_{b + 1} {s:.17g}")
    cmds.append(f"bond_style table linear {classing.bond_points}" if nb else "bond_style zero\nbond_coeff *")
    for t in range(nb):
        r = bond_table_grid(rest_of[t], classing.bond_points)
        c = coef[row_of[t]]
        f = -bond_force_np(r, rest_of[t], 0.5 * s_of[t], 0.5 * s_of[t], c, field.compress)
        e = bond_energy(r, rest_of[t], s_of[t], c, field.compress)
        name = f"tables/bond_{t + 1}.table"
        with open(os.path.join(out_dir, name), "w") as fh:
            fh.write(f"# {FORMAT}: polynomial bond (paper eq. 2), compression {field.bond_compression!r}, "
                     f"bond type {t + 1}\n")
            _write_table(fh, f"BOND_{t + 1}", r, e, f, f"N {classing.bond_points}")
        cmds.append(f"bond_coeff {t + 1} {name} BOND_{t + 1}")
    blen = np.linalg.norm(p[pairs[:, 1]] - p[pairs[:, 0]], axis=1) if len(pairs) else np.zeros(1)
    skin = float(tissue.radius.min())
    # the volumetric term (worker.Volumetric) needs the bonds of a bonded agent's neighbours
    reach = (2.5 if field.volumetric else 1.25) * float(blen.max())
    ghost = max(2.0 * float(rclass.max()), reach) + skin
    cmds += [f"neighbor {skin:.17g} bin", "neigh_modify every 1 delay 0 check yes",
             f"comm_modify cutoff {ghost:.17g}"]
    with open(os.path.join(out_dir, "system.in"), "w") as fh:
        fh.write("\n".join(cmds) + "\n")
    with h5py.File(os.path.join(out_dir, "agents.h5"), "w") as f:
        f.create_dataset("mobile", data=np.asarray(tissue.mobile, bool))
        f.create_dataset("radius", data=np.asarray(tissue.radius, np.float64))
        if field.volumetric:  # the volumetric term's inputs (worker.Volumetric), agent order
            k = np.full(m, float(field.volume_modulus)) if field.layer_volume_moduli is None else \
                np.asarray(field.layer_volume_moduli, np.float64)[tissue.layer]
            f.create_dataset("reference", data=np.asarray(tissue.reference, np.float64))
            f.create_dataset("bond_ptr", data=np.asarray(tissue.bond_ptr, np.int64))
            f.create_dataset("bond_nbr", data=np.asarray(tissue.bond_nbr, np.int64))
            f.create_dataset("kv", data=k * float(field.agent_volume))
        f.attrs["format"] = FORMAT
    meta = dict(format=FORMAT, n_atoms=m, n_bonds=int(len(pairs)), atom_types=nt, bond_types=int(nb),
                radius_classes_mm=rclass.tolist(),
                characteristic_force_n=float(characteristic_force(field, tissue.radius)),
                fire_dt0=0.1 * float(time_unit(field, tissue.radius)), skin_mm=skin, ghost_cutoff_mm=ghost,
                classing=asdict(classing), rest_length=field.rest_length,
                bond_compression=field.bond_compression, B_mpa=field.B, volumetric=bool(field.volumetric))
    with open(os.path.join(out_dir, "system.json"), "w") as fh:
        json.dump(meta, fh, indent=1)
    return meta


def classing_error(tissue, field, classing=None):
    """The force error of the classing alone (no table interpolation), at the tissue's
    current positions: exact per-pair forces (``ab_models.reference``) against the same
    pairs with class radii and class rest lengths. Returns a dict: max over bonds of
    |dF| / characteristic force, max over overlapping pairs of the same for Hertz, and the
    number of radius classes and bond types; agent_max_rel: max_i |dF_i| / characteristic
    force of the per-agent sums (what a LAMMPS force comparison sees)."""
    classing = classing or Classing()
    _check(tissue, field, classing)
    pairs, btype, row_of, s_of, rest_of, atype, rclass = bond_classes(tissue, field, classing)
    fchar = characteristic_force(field, tissue.radius)
    p, r = tissue.positions, tissue.radius
    coef = field.pair_table(tissue.n_layers)
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(p[j] - p[i], axis=1)
    rest = r[i] + r[j] if field.contact_rest else tissue.bond_rest_pairs()
    la, lb = tissue.layer[i].astype(np.int64), tissue.layer[j].astype(np.int64)
    exact = bond_force_np(d, rest, r[i], r[j], coef[la * tissue.n_layers + lb], field.compress)
    t = btype
    classed = bond_force_np(d, rest_of[t], 0.5 * s_of[t], 0.5 * s_of[t], coef[row_of[t]], field.compress)
    from scipy.spatial import cKDTree
    ov = cKDTree(p).query_pairs(2.0 * float(r.max()), output_type="ndarray")
    dv = np.linalg.norm(p[ov[:, 1]] - p[ov[:, 0]], axis=1) if len(ov) else np.zeros(0)
    he = hertz_force_np(dv, r[ov[:, 0]], r[ov[:, 1]], field.B) if len(ov) else np.zeros(0)
    hc = hertz_force_np(dv, rclass[atype[ov[:, 0]]], rclass[atype[ov[:, 1]]], field.B) if len(ov) else np.zeros(0)
    agent = np.zeros_like(p)  # per-agent force error: sum over its pairs of the pair errors
    for a, b, dist, df in ((i, j, d, classed - exact), (ov[:, 0], ov[:, 1], dv, he - hc)):
        if len(a):
            fv = (df / dist)[:, None] * (p[b] - p[a])
            np.add.at(agent, a, fv)
            np.add.at(agent, b, -fv)
    return dict(bond_max_rel=float(np.max(np.abs(classed - exact), initial=0.0) / fchar),
                hertz_max_rel=float(np.max(np.abs(hc - he), initial=0.0) / fchar),
                agent_max_rel=float(np.linalg.norm(agent, axis=1).max(initial=0.0) / fchar),
                radius_classes=len(rclass), bond_types=len(s_of))
