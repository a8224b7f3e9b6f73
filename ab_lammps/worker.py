"""The LAMMPS side (run by ``ab_lammps.runner`` under ``mpiexec`` with .venv-lammps's
python; imports only numpy, h5py and the lammps wheel).

    python -m ab_lammps.worker SYSTEM_DIR TASK OUT.h5 [--ftol N] [--maxiter K] [--dmax MM] [--dt T]
                               [--increment INC.h5 --substeps S] [--relax_iterations K]

Every rank builds the system written by ``ab_lammps.prepare`` (read_data, then the style
commands of system.in) and runs the task:

* ``forces``: ``run 0``; writes /forces (M,3) N, /stress_volume (M,6) N mm (``compute
  stress/atom NULL virial``: xx yy zz xy xz yz of sum_j F_ij (d_ij / 2) n n^T, tension
  positive; divide by the agent volume for MPa), /positions (M,3) mm and the potential
  energy (N mm); every rank writes its pairs and bonds with their scalar forces to
  OUT.h5.rankK (``write_pair_forces``, read by ``runner.virial_stress_eq4``);
* ``minimize``: FIRE (``min_style fire``, ``min_modify norm max``: stop when max_i |F_i| <
  ftol N, each iteration moving no atom more than dmax mm) with the immobile axes of
  agents.h5 held by ``fix setforce`` (their force components zeroed); writes /positions
  (M,3) mm, /forces (M,3) N (masked), iterations and the final max |F_i|;
* ``drive``: S times: every atom (mobile or not, all axes) moved by its own 1/S of the
  prescribed increment (/increment (M,3) mm of INC.h5; ``fix property/atom d_dux d_duy
  d_duz``, atom variables and ``displace_atoms all move v_dux v_duy v_duz``; ``fix move``
  is not applied during minimisation), then FIRE as in ``minimize``; writes as
  ``minimize`` (iterations summed over the substeps);
* ``history``: the whole agent drive of the pipeline in one process group (``history``):
  every FE load step's increment of /increments (S-1,M,3) mm of INC.h5 in S sub-steps,
  each followed by ``--relax_iterations`` FIRE iterations; then the lumen (and end)
  components /fixed at /fixed_values, the mobility /mobile_final, FIRE to ftol within
  maxiter and the pairs as in ``forces``; writes /step_positions (S-1,M,3) mm (after each
  load step), /positions, /forces (masked), per-step iterations and the final ones.

Results are in the project's agent order (atom id - 1), written by rank 0.
"""
import argparse
import json
import os
import resource
import sys
import time

import h5py
import numpy as np
from lammps import LMP_STYLE_LOCAL, LMP_TYPE_ARRAY, lammps


def _by_id(lmp, name, count, natoms):
    """(natoms, count) float64 of the per-atom quantity ``name`` (an atom property such as
    "x", "f", or "c_ID" of a per-atom compute) gathered over all ranks in atom-id order."""
    gather = lmp.gather if name.startswith("c_") else lmp.gather_atoms
    return np.ctypeslib.as_array(gather(name, 1, count)).reshape(natoms, count).copy()


def build(lmp, system_dir, mobile):
    """Define the system on every rank; mobility codes (bit a set: axis a immobile) into
    the per-atom property i_mob; one ``fix setforce`` group per code present."""
    # special_bonds before read_data: with the default weights (0) read_data builds 1-3 and 1-4
    # lists (hundreds to thousands of entries per agent); weights 1: Hertz acts on bonded pairs too
    lmp.commands_list(["units lj", "atom_style bond", "atom_modify map array", "boundary m m m",
                       "special_bonds lj/coul 1.0 1.0 1.0", "read_data system.data", "include system.in",
                       "thermo_modify norm no"])
    lmp.command("fix mobility all property/atom i_mob ghost no")
    with open("system.json") as fh:
        volumetric = json.load(fh).get("volumetric", False)
    if volumetric:  # before any fix setforce (``hold``): the held components are zeroed after it
        with h5py.File("agents.h5", "r") as f:
            lmp._ab_volumetric = Volumetric(lmp, f)  # kept alive: LAMMPS holds only the callback
    return set_mobility(lmp, mobile)


#: ab_models.volumetric.SPAN_MIN (an agent whose bonds span 3D poorly carries no volumetric term)
SPAN_MIN = 0.3


class Volumetric:
    """The volumetric many-body term (``ab_models.volumetric``, plain NumPy) as a ``fix
    external`` (pf/callback; honoured by the minimisers too) on every rank: for the owned
    atoms, f_i = sum_j (Q_i + Q_j) D_ij over i's bonds, with Q of every local atom (owned or
    ghost) whose bonded partners are all local (the ghost cut-off covers 2.5 bond lengths),
    from the global bond CSR and reference positions of agents.h5 mapped to local indices
    by atom id. Energy (N mm): this rank's owned atoms' (K V / 2)(J_i - 1)^2."""

    def __init__(self, lmp, h5):
        self.lmp = lmp
        self.ref = h5["reference"][()]
        self.ptr = h5["bond_ptr"][()]
        self.nbr = h5["bond_nbr"][()]
        self.kv = h5["kv"][()]
        self.g2l = np.full(len(self.ref), -1, np.int64)
        lmp.command("fix volumetric all external pf/callback 1 1")
        lmp.set_fix_external_callback("volumetric", self.callback, None)
        lmp.command("fix_modify volumetric energy yes")

    def terms(self, ids, x):
        """Q (L,3,3) N/mm, ok (L,) bool and J (L,) of the local atoms (ids agent indices (L,),
        x (L,3) mm); ok False: the atom has no term or a partner not on this rank."""
        n = len(ids)
        self.g2l[ids] = np.arange(n)
        deg = self.ptr[ids + 1] - self.ptr[ids]
        own = np.repeat(np.arange(n), deg)
        start = np.repeat(self.ptr[ids] - np.cumsum(deg) + deg, deg)
        partner = self.nbr[np.arange(len(own)) + start]
        lj = self.g2l[partner]
        complete = np.ones(n, bool)
        complete[own[lj < 0]] = False
        use = complete[own]
        i, j, gj = own[use], lj[use], partner[use]
        d = self.ref[gj] - self.ref[ids[i]]
        r = x[j] - x[i]
        a = np.zeros((n, 3, 3))
        b = np.zeros((n, 3, 3))
        np.add.at(a, i, r[:, :, None] * d[:, None, :])
        np.add.at(b, i, d[:, :, None] * d[:, None, :])
        trb = np.trace(b, axis1=1, axis2=2) / 3.0
        ok = complete & (deg >= 3) & (np.linalg.det(b) > SPAN_MIN * trb ** 3)
        q = np.zeros((n, 3, 3))
        jac = np.ones(n)
        if ok.any():
            binv = np.linalg.inv(b[ok])
            f = a[ok] @ binv
            jac[ok] = np.linalg.det(f)
            cof = jac[ok][:, None, None] * np.linalg.inv(f).transpose(0, 2, 1)
            q[ok] = (self.kv[ids[ok]] * (jac[ok] - 1.0))[:, None, None] * cof @ binv
        self.g2l[ids] = -1
        return q, ok, complete, jac, own, partner

    def pressure_terms(self):
        """(agent indices (n,), K V (J_i - 1) J_i (n,) N mm) of this rank's owned atoms (0
        without the term): the volumetric term's virial, added to the diagonal of eq. 4."""
        lmp = self.lmp
        nlocal = lmp.extract_setting("nlocal")
        nall = nlocal + lmp.extract_setting("nghost")
        ids = lmp.numpy.extract_atom("id", nelem=nall)[:nall].astype(np.int64) - 1
        x = lmp.numpy.extract_atom("x", nelem=nall, dim=3)[:nall]
        _, ok, _, jac, _, _ = self.terms(ids, x)
        diag = np.where(ok, self.kv[ids] * (jac - 1.0) * jac, 0.0)
        return ids[:nlocal], diag[:nlocal]

    def callback(self, caller, step, nlocal, tag, x_owned, fext):
        lmp = self.lmp
        nall = nlocal + lmp.extract_setting("nghost")
        ids = lmp.numpy.extract_atom("id", nelem=nall)[:nall].astype(np.int64) - 1
        x = lmp.numpy.extract_atom("x", nelem=nall, dim=3)[:nall]
        q, ok, complete, jac, own, partner = self.terms(ids, x)
        if not complete[:nlocal].all():
            raise RuntimeError("ab_lammps.worker: an owned atom's bonded partner is not on its rank; "
                               "raise the ghost cut-off (comm_modify cutoff)")
        self.g2l[ids] = np.arange(nall)
        sel = own < nlocal
        i, gj = own[sel], partner[sel]
        j = self.g2l[gj]
        self.g2l[ids] = -1
        # an owned atom's partner j must carry its own complete Q: its bonds within 2 bond lengths of i
        if not complete[j].all():
            raise RuntimeError("ab_lammps.worker: a bonded partner's bonds reach beyond this rank's ghosts; "
                               "raise the ghost cut-off (comm_modify cutoff)")
        d = self.ref[gj] - self.ref[ids[i]]
        f = np.zeros((nlocal, 3))
        np.add.at(f, i, np.einsum("kab,kb->ka", q[i] + q[j], d))
        fext[:nlocal] = f  # rows in local order, as ids[:nlocal] (and tag)
        o = ok[:nlocal]
        energy = float(np.sum(0.5 * self.kv[ids[:nlocal][o]] * (jac[:nlocal][o] - 1.0) ** 2))
        lmp.fix_external_set_energy_global("volumetric", energy)


def hold(lmp, present, tag=""):
    """``fix setforce`` zeroing the immobile components of each mobility group (i_mob codes
    ``present``); ``tag`` tells the names of a later set (``release`` removes a set)."""
    for c in present:
        comps = " ".join("0.0" if c >> a & 1 else "NULL" for a in range(3))
        lmp.commands_list([f"variable is{tag}{c} atom \"i_mob == {c}\"", f"group held{tag}{c} variable is{tag}{c}",
                           f"fix hold{tag}{c} held{tag}{c} setforce {comps}"])


def release(lmp, present, tag=""):
    """Remove the ``fix setforce`` set made by ``hold(lmp, present, tag)``."""
    for c in present:
        lmp.commands_list([f"unfix hold{tag}{c}", f"group held{tag}{c} delete"])


def set_mobility(lmp, mobile):
    """Write the mobility codes of ``mobile`` (M,3) bool, agent order, into i_mob on every
    rank; returns the codes present (those with an immobile axis)."""
    code = (~np.asarray(mobile, bool)).astype(np.int64) @ np.array([1, 2, 4])
    nlocal = lmp.extract_setting("nlocal")
    ids = lmp.numpy.extract_atom("id")[:nlocal]
    lmp.numpy.extract_atom("i_mob")[:nlocal] = code[ids - 1]
    return [int(c) for c in np.unique(code) if c]


def displace(lmp, inc, fraction):
    """Move every local atom by ``fraction`` x its row of ``inc`` (M,3) mm (agent order) with
    ``displace_atoms`` (atom variables v_dux ... of ``fix increment``, set by atom id)."""
    nlocal = lmp.extract_setting("nlocal")  # the local order changes with every rebuild
    ids = lmp.numpy.extract_atom("id")[:nlocal] - 1
    for k, name in enumerate(("d_dux", "d_duy", "d_duz")):
        lmp.numpy.extract_atom(name)[:nlocal] = inc[ids, k] * fraction
    lmp.command("displace_atoms all move v_dux v_duy v_duz units box")


def minimize(lmp, ftol, maxiter):
    """FIRE (the min_style set up in ``main``) to max_i |F_i| < ftol N or ``maxiter``
    iterations (ftol 0: exactly maxiter); returns the iterations done."""
    if maxiter < 1:
        return 0
    lmp.commands_list(["reset_timestep 0", f"minimize 0.0 {ftol!r} {int(maxiter)} {10 * int(maxiter)}"])
    return int(lmp.get_thermo("step"))


def masked_forces(lmp, natoms, mobile):
    """Forces (M,3) N in agent order with the immobile components zeroed, and max_i |F_i|."""
    f = _by_id(lmp, "f", 3, natoms)
    f[~mobile] = 0.0
    return f, float(np.sqrt((f * f).sum(axis=1)).max(initial=0.0))


def history(lmp, natoms, present, mobile, path, a):
    """Task ``history``: drive through every load step of ``path`` (HDF5: /increments
    (S-1,M,3) mm; per step ``a.substeps`` sub-steps, each a displacement by its share then
    up to ``a.relax_iterations`` FIRE iterations, stopping at ``a.relax_ftol`` N), then put
    the components /fixed (M,3) bool at /fixed_values (M,3) mm, hold /mobile_final (M,3)
    bool, equilibrate by FIRE to ``a.ftol`` within ``a.maxiter`` and evaluate the forces
    and pairs (``write_pair_forces``). Returns (arrays, attrs) for the result file."""
    with h5py.File(path, "r") as f:
        incs, fixed = f["increments"], f["fixed"][()]
        values, mobile_final = f["fixed_values"][()], f["mobile_final"][()]
        n_steps = incs.shape[0]
        steps = np.empty((n_steps, natoms, 3)) if lmp.extract_setting("world_rank") == 0 else None
        iterations = []
        t_steps = []
        for s in range(n_steps):
            t0 = time.perf_counter()
            inc = incs[s]
            it = 0
            for _ in range(a.substeps):
                displace(lmp, inc, 1.0 / a.substeps)
                it += minimize(lmp, a.relax_ftol, a.relax_iterations)
            iterations.append(it)
            x = _by_id(lmp, "x", 3, natoms)
            if steps is not None:
                steps[s] = x
            t_steps.append(time.perf_counter() - t0)
    # the lumen (and end) components at their final FE positions, then the new mobility
    nlocal = lmp.extract_setting("nlocal")
    ids = lmp.numpy.extract_atom("id")[:nlocal] - 1
    x = lmp.numpy.extract_atom("x")
    for k in range(3):
        sel = fixed[ids, k]
        x[:nlocal, k][sel] = values[ids[sel], k]
    release(lmp, present)
    present = set_mobility(lmp, mobile_final)
    hold(lmp, present, tag="f")
    t0 = time.perf_counter()
    final = minimize(lmp, a.ftol, a.maxiter)
    res = {"step_positions": steps, "positions": _by_id(lmp, "x", 3, natoms)}
    res["forces"], fmax = masked_forces(lmp, natoms, mobile_final)
    attrs = dict(step_iterations=np.array(iterations, np.int64), step_wall_s=np.array(t_steps),
                 iterations=final, max_force_n=fmax, equilibrate_wall_s=time.perf_counter() - t0)
    return res, attrs


def write_pair_forces(lmp, path):
    """This rank's pairs (each pair and bond of the system is on exactly one rank): the
    Hertz pairs within their cut-off and the bonds, as atom ids (K,2) and scalar force
    F (K,) N (> 0 attraction), into ``path`` (HDF5) for the exact eq. 4 virial; with the
    volumetric term also its owned atoms' K V (J_i - 1) J_i (N mm, ``Volumetric.pressure_terms``)."""
    lmp.commands_list(["compute pid all property/local patom1 patom2", "compute pf all pair/local dist force",
                       "compute bid all property/local batom1 batom2", "compute bf all bond/local dist force"])
    lmp.command("run 0 post no")  # extract_compute evaluates the local computes at this step
    with h5py.File(path, "w") as h:
        for ids, val, name in (("pid", "pf", "pair"), ("bid", "bf", "bond")):
            i = lmp.numpy.extract_compute(ids, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY)
            v = lmp.numpy.extract_compute(val, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY)
            i = np.zeros((0, 2)) if i is None else np.array(i, np.float64).reshape(-1, 2)
            v = np.zeros((0, 2)) if v is None else np.array(v, np.float64).reshape(-1, 2)
            if len(i) != len(v):
                raise RuntimeError(f"ab_lammps.worker: {name} ids ({len(i)}) and forces ({len(v)}) differ in length")
            h.create_dataset(f"{name}_ids", data=i.astype(np.int64))
            h.create_dataset(f"{name}_dist", data=v[:, 0])
            # pair/local and bond/local "force": the scalar pair force, LAMMPS's sign (> 0 repulsive)
            h.create_dataset(f"{name}_force", data=v[:, 1])
        vol = getattr(lmp, "_ab_volumetric", None)
        if vol is not None:
            ids, diag = vol.pressure_terms()
            h.create_dataset("volumetric_ids", data=ids + 1)
            h.create_dataset("volumetric_diag", data=diag)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="ab_lammps.worker")
    ap.add_argument("system_dir")
    ap.add_argument("task", choices=("forces", "minimize", "drive", "history"))
    ap.add_argument("out")
    ap.add_argument("--ftol", type=float, default=1e-6, help="N: stop FIRE when max_i |F_i| < ftol")
    ap.add_argument("--maxiter", type=int, default=20000)
    ap.add_argument("--dmax", type=float, default=1e-3, help="mm: largest move of an atom per FIRE iteration")
    ap.add_argument("--dt", type=float, default=None,
                    help="FIRE's initial time step (lj time units; default system.json's fire_dt0, as ab_models)")
    ap.add_argument("--increment", help="HDF5 file with /increment (M,3) mm (task drive) or /increments "
                    "(S-1,M,3) mm, /fixed, /fixed_values, /mobile_final (M,3) (task history)")
    ap.add_argument("--substeps", type=int, default=1)
    ap.add_argument("--relax_iterations", type=int, default=10, help="FIRE iterations per sub-step (history)")
    ap.add_argument("--relax_ftol", type=float, default=0.0, help="N: per-sub-step FIRE stop (history; 0: none)")
    ap.add_argument("--threads", type=int, default=1, help="OpenMP threads per rank (OPENMP package suffix)")
    a = ap.parse_args(argv)
    out = os.path.abspath(a.out)
    inc = None
    if a.task == "drive":
        with h5py.File(os.path.abspath(a.increment), "r") as f:
            inc = f["increment"][()]
    if a.increment:
        a.increment = os.path.abspath(a.increment)
    os.chdir(a.system_dir)
    if a.dt is None:
        with open("system.json") as fh:
            a.dt = float(json.load(fh)["fire_dt0"])
    args = ["-log", "none", "-screen", "none", "-nocite"]
    if a.threads > 1:
        args += ["-pk", "omp", str(a.threads), "-sf", "omp"]
    lmp = lammps(cmdargs=args)
    rank = lmp.extract_setting("world_rank")
    with h5py.File("agents.h5", "r") as f:
        mobile = f["mobile"][()]
    present = build(lmp, ".", mobile)
    natoms = lmp.get_natoms()
    res = {}
    attrs = dict(ranks=lmp.extract_setting("world_size"), task=a.task, lammps_version=lmp.version())
    t0 = time.perf_counter()
    if a.task == "forces":
        lmp.commands_list(["compute sa all stress/atom NULL virial", "compute sasum all reduce sum c_sa[1]",
                           "thermo_style custom step pe c_sasum", "run 0"])
        attrs["energy_nmm"] = lmp.get_thermo("pe")
        res["forces"] = _by_id(lmp, "f", 3, natoms)
        res["stress_volume"] = _by_id(lmp, "c_sa", 6, natoms)
        res["positions"] = _by_id(lmp, "x", 3, natoms)
        write_pair_forces(lmp, f"{out}.rank{rank}")
    else:
        hold(lmp, present)
        # FIRE parameters as ab_models.fire.FireParameters: dtmax = 10 dt0, dtmin = 0.01 dt0, nmin 5, finc 1.1,
        # fdec 0.5, astart 0.1, falpha 0.99
        lmp.commands_list(["thermo_style custom step pe fmax fnorm", "thermo 1000", f"timestep {a.dt!r}",
                           "min_style fire", f"min_modify norm max dmax {a.dmax!r} tmax 10.0 tmin 0.01 delaystep 5 "
                           "dtgrow 1.1 dtshrink 0.5 alpha0 0.1 alphashrink 0.99", "reset_timestep 0"])
        iterations = 0
        if a.task != "minimize":
            lmp.commands_list(["fix increment all property/atom d_dux d_duy d_duz ghost no",
                               "variable dux atom d_dux", "variable duy atom d_duy", "variable duz atom d_duz"])
        if a.task == "minimize":
            iterations = minimize(lmp, a.ftol, a.maxiter)
        elif a.task == "drive":
            for _ in range(a.substeps):
                displace(lmp, inc, 1.0 / a.substeps)
                iterations += minimize(lmp, a.ftol, a.maxiter)
        if a.task == "history":
            r, more = history(lmp, natoms, present, mobile, a.increment, a)
            res.update(r)
            attrs.update(more)
            write_pair_forces(lmp, f"{out}.rank{rank}")
        else:
            attrs["iterations"] = iterations
            res["positions"] = _by_id(lmp, "x", 3, natoms)
            res["forces"], attrs["max_force_n"] = masked_forces(lmp, natoms, mobile)
    attrs["wall_s"] = time.perf_counter() - t0
    attrs["peak_rss_mb_rank0"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if rank == 0:
        with h5py.File(out, "w") as h:
            for k, v in res.items():
                if v is not None:
                    h.create_dataset(k, data=v)
            for k, v in attrs.items():
                h.attrs[k] = v
    lmp.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
