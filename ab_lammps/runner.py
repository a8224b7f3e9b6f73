"""Run ``ab_lammps.worker`` in its own process group: ``mpiexec -n K`` of the mpich wheel
with .venv-lammps's python (the wheel's MPICH cannot share a process with Debian's MPI).

The venv is ``$AB_LAMMPS_VENV`` or ``.venv-lammps`` at the repository root (made by
``scripts/setup_lammps.sh``, ``make setup-lammps``)."""
import glob
import os
import subprocess

import h5py
import numpy as np

from ab_models.errors import ABInputError, NumericalError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def lammps_venv():
    """Path of the LAMMPS venv, or None if it is not set up."""
    v = os.environ.get("AB_LAMMPS_VENV", os.path.join(ROOT, ".venv-lammps"))
    ok = all(os.path.exists(os.path.join(v, "bin", x)) for x in ("python", "mpiexec"))
    return v if ok else None


def run_worker(system_dir, task, out, ranks=1, timeout=3600, **options):
    """Run ``task`` ("forces", "minimize", "drive" or "history") of the worker on the system in ``system_dir``
    (``prepare.prepare_system``) on ``ranks`` MPI ranks; options: ftol (N), maxiter, dmax
    (mm), dt, threads, increment (an HDF5 file with /increment (M,3) mm, ``write_increment``,
    for "drive"; ``write_history`` for "history"), substeps, relax_iterations, relax_ftol (N)
    (see ``ab_lammps.worker``). Returns (arrays dict, attrs dict) of the
    result file ``out``. ABInputError if .venv-lammps is missing; NumericalError with the
    worker's last error lines if LAMMPS fails (e.g. a bond stretched beyond its table)."""
    venv = lammps_venv()
    if venv is None:
        raise ABInputError("ab_lammps: no LAMMPS venv (.venv-lammps or $AB_LAMMPS_VENV); run make setup-lammps")
    if int(ranks) < 1:
        raise ABInputError(f"ab_lammps: ranks must be >= 1, got {ranks!r}")
    # the caller may run under Open MPI (mpi4py, dolfinx): its launcher's variables must not reach MPICH
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_", "PRTE_"))}
    lib = os.path.join(venv, "lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    env["PYTHONPATH"] = ROOT
    env.setdefault("OMP_NUM_THREADS", str(options.get("threads", 1)))
    cmd = [os.path.join(venv, "bin", "mpiexec"), "-n", str(int(ranks)), os.path.join(venv, "bin", "python"),
           "-m", "ab_lammps.worker", os.path.abspath(system_dir), task, os.path.abspath(out)]
    for k, v in options.items():
        v = os.path.abspath(v) if k == "increment" else v
        cmd += [f"--{k}", repr(v) if isinstance(v, float) else str(v)]
    for stale in glob.glob(glob.escape(os.path.abspath(out)) + ".rank*"):
        os.remove(stale)
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        tail = " | ".join(line for line in (proc.stderr + proc.stdout).strip().splitlines()[-4:])
        raise NumericalError(f"ab_lammps: the LAMMPS worker ({task}, {ranks} rank(s)) failed: {tail}")
    with h5py.File(out, "r") as f:
        return {k: f[k][()] for k in f}, dict(f.attrs)


def stress_mpa(stress_volume, volume):
    """Per-agent virial stress (M,3,3) MPa from the worker's stress_volume (M,6) N mm
    (xx yy zz xy xz yz) and the agent volume in use (scalar or (M,) mm^3)."""
    s = np.asarray(stress_volume, np.float64)
    out = np.empty((s.shape[0], 3, 3))
    for a, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
        out[:, i, j] = out[:, j, i] = s[:, a]
    return out / np.broadcast_to(np.asarray(volume, np.float64), s.shape[:1])[:, None, None]


def write_increment(path, increment):
    """Write a prescribed displacement increment (M,3) mm, agent order, for task "drive"."""
    inc = np.ascontiguousarray(increment, np.float64)
    if inc.ndim != 2 or inc.shape[1] != 3 or not np.all(np.isfinite(inc)):
        raise ABInputError(f"ab_lammps: increment must be finite (M,3) mm, got shape {inc.shape}")
    with h5py.File(path, "w") as f:
        f.create_dataset("increment", data=inc)
    return path


def write_history(path, increments, fixed, fixed_values, mobile_final):
    """Write the input of task "history": the per-load-step increments (S-1,M,3) mm, the
    components set after the drive (fixed (M,3) bool, at fixed_values (M,3) mm) and the
    mobility of the final equilibration (mobile_final (M,3) bool), agent order."""
    inc = np.ascontiguousarray(increments, np.float64)
    m = inc.shape[1] if inc.ndim == 3 else -1
    if inc.ndim != 3 or inc.shape[2] != 3 or not np.all(np.isfinite(inc)):
        raise ABInputError(f"ab_lammps: increments must be finite (S-1,M,3) mm, got shape {inc.shape}")
    for name, a in (("fixed", fixed), ("fixed_values", fixed_values), ("mobile_final", mobile_final)):
        if np.shape(a) != (m, 3):
            raise ABInputError(f"ab_lammps: {name} must be ({m},3), got shape {np.shape(a)}")
    with h5py.File(path, "w") as f:
        f.create_dataset("increments", data=inc)
        f.create_dataset("fixed", data=np.asarray(fixed, bool))
        f.create_dataset("fixed_values", data=np.where(fixed, fixed_values, 0.0).astype(np.float64))
        f.create_dataset("mobile_final", data=np.asarray(mobile_final, bool))
    return path


def pair_forces(out):
    """The pairs of a "forces" result ``out``, from its per-rank files (out.rank0, ...):
    (ids (K,2) agent indices, scalar force F (K,) N, > 0 attraction) over the Hertz pairs
    within their cut-off and then the bonds; every pair of the system exactly once."""
    ids, force = [], []
    for path in sorted(glob.glob(glob.escape(os.path.abspath(out)) + ".rank*")):
        with h5py.File(path, "r") as f:
            for name in ("pair", "bond"):  # LAMMPS's sign: > 0 repulsive
                ids.append(f[f"{name}_ids"][()].reshape(-1, 2) - 1)
                force.append(-f[f"{name}_force"][()])
    if not ids:
        raise ABInputError(f"ab_lammps: no per-rank pair files {out}.rank*; run the worker's task 'forces' first")
    return np.concatenate(ids).astype(np.int64), np.concatenate(force)


def virial_stress_eq4(out, positions, radius, volume):
    """Per-agent virial stress (M,3,3) MPa of paper eq. 4 with its lever arm
    l_ij = R_i + (d_ij - R_i - R_j)/2 (exact for unequal radii, where compute stress/atom's
    d/2 is not): sigma_i = 1/V_i sum_j F_ij l_ij n n^T, from the pairs of a "forces" result
    ``out`` (``pair_forces``), its positions (M,3) mm, the agents' radii (M,) mm and the
    agent volume in use (scalar or (M,) mm^3). With the volumetric term, its virial
    K V (J_i - 1) J_i (N mm, written by the worker per rank) is added on the diagonal, as
    ab_models' ``tissue_virial_stress`` does."""
    ids, f = pair_forces(out)
    p = np.asarray(positions, np.float64)
    r = np.asarray(radius, np.float64)
    i, j = ids[:, 0], ids[:, 1]
    vec = p[j] - p[i]
    d = np.linalg.norm(vec, axis=1)
    nn = np.einsum("ka,kb->kab", vec, vec) / (d * d)[:, None, None]
    gap = 0.5 * (d - r[i] - r[j])
    out_s = np.zeros((p.shape[0], 3, 3))
    np.add.at(out_s, i, (f * (r[i] + gap))[:, None, None] * nn)
    np.add.at(out_s, j, (f * (r[j] + gap))[:, None, None] * nn)
    for path in sorted(glob.glob(glob.escape(os.path.abspath(out)) + ".rank*")):
        with h5py.File(path, "r") as h:
            if "volumetric_diag" in h:
                k = h["volumetric_ids"][()] - 1
                out_s[k] += h["volumetric_diag"][()][:, None, None] * np.eye(3)
    return out_s / np.broadcast_to(np.asarray(volume, np.float64), r.shape)[:, None, None]
