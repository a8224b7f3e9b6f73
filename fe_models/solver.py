"""Quasi-static pressurisation: follower pressure on the lumen, load steps, Newton, cutbacks.

Residual (reference configuration, Nanson's formula for the deformed lumen):

    R(u; v) = int P(F) : grad v dX  +  int_lumen p J F^-T N . v dA

with P = dW/dF of the reduced polynomial (isochoric part on the 2x2x2 Gauss rule,
volumetric part on one point, see ``material``). The pressure ramps linearly in
``load_steps`` steps; each step is solved by Newton's method with the consistent
Jacobian (non-symmetric because of the follower load). A step that fails (Newton does
not converge, NaN, inverted cells) is halved, up to ``max_cutbacks`` times, after which
``ConvergenceError`` names the pressure reached.

Linear solvers (``SolverSettings.linear``; docs/fe_models.md has when each is chosen and
what it costs): ``lagged_lu`` (GMRES preconditioned by a reused MUMPS LU of an earlier
Jacobian), ``mumps`` (a fresh LU every iteration: exact Newton), ``gamg`` (GMRES + PETSc
smoothed-aggregation AMG with the rigid-body near-nullspace), ``gmg`` (GMRES + the
geometric multigrid of ``multigrid`` on a serial structured tube), and ``auto`` (see
``PressurizedTube.choose_linear``). Krylov tolerances follow Eisenstat-Walker (inexact
Newton) below ``krylov_rtol_max`` and are never tighter than the Newton tolerance needs.

Rigid motion is removed by exact symmetry conditions of the axisymmetric problem:
u_z = 0 on the plane z = 0, u_y = 0 on the plane y = 0 (both cut planes of the quarter
sector), and for free ends u_x = 0 on the mid cross-section (or, if no nodes lie on it,
at one node). Fixed ends: u_x = 0 on both end planes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

import dolfinx.fem
import dolfinx.la
import dolfinx.mesh

from . import compat
from .errors import ConvergenceError, FEInputError
from .material import cauchy_stress, isochoric_energy, kinematics, volumetric_energy
from .mesh import END_X0, END_X1, LUMEN
from .multigrid import TubeMultigrid, tube_shape
from .settings import LINEAR_SOLVERS, SolverSettings

#: cylindrical stress components of the ParaView output (``cylindrical_stress_fields``)
CYLINDRICAL_COMPONENTS = ("rr", "tt", "xx", "rt", "rx", "tx")
AUTO_DIRECT_DOFS = 1_500_000   # beyond this the LU's memory (~2 GB per 250k dofs) grows
# auto on a serial tube_mesh: gmg beyond this. Measured to 258k dofs, gmg's cost per Newton
# iteration grows as dofs^1.05 and the lagged LU's as dofs^1.42 (upper halves of the
# benchmark ladder; gmg 1.7x slower at 258k): the two fits cross near 1.05M dofs.
AUTO_GMG_DOFS = 1_000_000
_DEBUG = bool(os.environ.get("FE_MODELS_DEBUG"))
# The hyperelastic kernels are dominated by pow() and divisions; -ffast-math makes them
# about 4x faster (checked: same matrix to round-off). Compile-only flag: the JIT modules
# are not linked with crtfastmath, so the process's floating-point mode is unchanged.
JIT_OPTIONS = {"cffi_extra_compile_args": ["-O2", "-ffast-math"]}
# smoothed-aggregation AMG of gamg
GAMG_OPTIONS = {"pc_gamg_type": "agg", "pc_gamg_agg_nsmooths": 1, "pc_gamg_threshold": 0.02,
                "mg_levels_ksp_type": "chebyshev", "mg_levels_pc_type": "jacobi",
                "mg_levels_ksp_max_it": 2}


def _is_tube_mesh(femesh) -> bool:
    """True for a mesh made by ``fe_models.mesh.tube_mesh`` (what ``gmg`` needs)."""
    try:
        tube_shape(femesh)
    except FEInputError:
        return False
    return True


@dataclasses.dataclass
class StepRecord:
    load: float
    pressure_mpa: float
    newton_iterations: int
    cutbacks: int


class _NewtonFailure(Exception):
    pass


def _rigid_body_modes(V):
    """Six rigid-body modes (translations, rotations) as a PETSc near-nullspace."""
    x = V.tabulate_dof_coordinates()
    n_owned = V.dofmap.index_map.size_local
    x = x[:n_owned]
    bs = V.dofmap.index_map_bs
    vecs = [dolfinx.la.create_petsc_vector(V.dofmap.index_map, bs) for _ in range(6)]
    arrays = [np.zeros((n_owned, 3)) for _ in range(6)]
    for k in range(3):
        arrays[k][:, k] = 1.0
    arrays[3][:, 0], arrays[3][:, 1] = -x[:, 1], x[:, 0]
    arrays[4][:, 0], arrays[4][:, 2] = x[:, 2], -x[:, 0]
    arrays[5][:, 2], arrays[5][:, 1] = x[:, 1], -x[:, 2]
    for vec, a in zip(vecs, arrays):
        with vec.localForm() as loc:
            loc.array[: 3 * n_owned] = a.ravel()
    # orthonormalise for GAMG's benefit
    for i, v in enumerate(vecs):
        for w in vecs[:i]:
            v.axpy(-v.dot(w), w)
        v.scale(1.0 / v.norm())
    return PETSc.NullSpace().create(vectors=vecs, comm=V.mesh.comm)


class PressurizedTube:
    """The FE problem of one run: forms, boundary conditions, linear solver.

    ``materials``: list of ReducedPolynomial; ``ends``: "fixed" or "free";
    ``solver``: SolverSettings; ``cell_material``: index into ``materials`` for every
    local cell (owned and ghost), or None for a single material.
    """

    def __init__(self, femesh, materials, ends, solver: SolverSettings, cell_material=None):
        self.femesh = femesh
        self.mesh = mesh = femesh.mesh
        self.comm = mesh.comm
        self.ends = ends
        self.options = solver
        self.materials = list(materials)
        V = self.V = compat.vector_space(mesh, 1)
        self.u = dolfinx.fem.Function(V, name="displacement")
        self.num_dofs = V.dofmap.index_map.size_global * V.dofmap.index_map_bs
        self.linear = self.choose_linear()
        self.pressure = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        c = self._material_fields(cell_material)
        self._forms(c)
        self.bcs = self._boundary_conditions()
        self.unit_load_norm = self._unit_load_norm()
        # blocked storage (3x3 per node pair) makes insertion and LU faster; the multigrid
        # preconditioners want AIJ
        self.A = compat.create_matrix(self.a, "aij" if self.linear in ("gamg", "gmg") else "baij")
        self.b = compat.create_vector(self.R)
        self.dx = self.b.duplicate()
        self._gmg = None
        self._setup_ksp()
        # one record per Newton iteration (residual, Jacobian, linear solve)
        self.iteration_log = []

    def _material_fields(self, cell_material):
        """Cell-wise (DG0) C_i0 and D1, so one compiled form serves any number of layers;
        returns C_i0 as a UFL vector."""
        mesh = self.mesh
        nmax = max(m.n_terms for m in self.materials)
        self.coef = dolfinx.fem.Function(compat.vector_dg0_space(mesh, nmax), name="C_i0")
        self.d1 = dolfinx.fem.Function(compat.scalar_dg0_space(mesh), name="D1")
        ncells = mesh.topology.index_map(3).size_local + mesh.topology.index_map(3).num_ghosts
        idx = np.zeros(ncells, dtype=np.int64) if cell_material is None else \
            np.asarray(cell_material, dtype=np.int64)
        table = np.zeros((len(self.materials), nmax))
        for k, m in enumerate(self.materials):
            table[k, : m.n_terms] = m.coefficients
        cd = compat.cell_dofs(self.coef.function_space, 1)[:, 0]
        self.coef.x.array.reshape(-1, nmax)[cd] = table[idx]
        cd1 = compat.cell_dofs(self.d1.function_space, 1)[:, 0]
        self.d1.x.array[cd1] = np.array([m.d1 for m in self.materials])[idx]
        return ufl.as_vector([self.coef[i] for i in range(nmax)])

    def _forms(self, c):
        """Residual, Jacobian, lumen load and the cell-centre expressions (compiled)."""
        mesh, V, u = self.mesh, self.V, self.u
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        F, J = kinematics(u)
        dx_iso = ufl.Measure("dx", domain=mesh,
                             metadata={"quadrature_degree": self.options.quadrature_degree})
        dx_vol = ufl.Measure("dx", domain=mesh, metadata={
            "quadrature_degree": self.options.volumetric_quadrature_degree})
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=self.femesh.facet_tags,
                         metadata={"quadrature_degree": 2})
        N = ufl.FacetNormal(mesh)
        energy = isochoric_energy(F, J, c) * dx_iso + volumetric_energy(J, self.d1) * dx_vol
        traction = self.pressure * J * ufl.inv(F).T * N
        residual = ufl.derivative(energy, u, v) + ufl.inner(traction, v) * ds(LUMEN)
        self.R = compat.form(residual, JIT_OPTIONS)
        self.a = compat.form(ufl.derivative(residual, u, du), JIT_OPTIONS)
        self._unit_load = compat.form(ufl.inner(N, v) * ds(LUMEN))   # f_ext per unit pressure
        # cell-centre stress and deformed centre (for the history)
        self.sigma = dolfinx.fem.Function(compat.tensor_dg0_space(mesh), name="stress")
        self.centre = dolfinx.fem.Function(compat.vector_dg0_space(mesh), name="centre")
        self._sigma_expr = compat.expression(cauchy_stress(F, J, c, self.d1), [[0.5, 0.5, 0.5]])
        self._centre_expr = compat.expression(ufl.SpatialCoordinate(mesh) + u, [[0.5, 0.5, 0.5]])
        self._cauchy = cauchy_stress(F, J, c, self.d1)
        self._cylindrical = None          # (expression, fields) of cylindrical_stress_fields

    def _unit_load_norm(self):
        """|f_ext| per unit pressure, Dirichlet rows removed (scales the Newton tolerance)."""
        b1 = compat.assemble_vector(self._unit_load)
        b1.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        compat.set_bc(b1, self.bcs)
        norm = b1.norm()
        b1.destroy()
        return norm

    # ------------------------------------------------------------------ boundary conditions
    def _boundary_conditions(self):
        mesh, V, geom, tol = self.mesh, self.V, self.femesh.geometry, self.femesh.tol
        fdim = mesh.topology.dim - 1
        tags = self.femesh.facet_tags
        zero = PETSc.ScalarType(0.0)
        mesh.topology.create_connectivity(0, mesh.topology.dim)
        mesh.topology.create_connectivity(fdim, mesh.topology.dim)
        bcs = []

        def count(vertices):
            n_owned = np.count_nonzero(vertices < mesh.topology.index_map(0).size_local)
            return self.comm.allreduce(n_owned, op=MPI.SUM)

        def vertex_bc(component, marker, what):
            verts = dolfinx.mesh.locate_entities(mesh, 0, marker)
            if count(verts) == 0:
                return None
            dofs = dolfinx.fem.locate_dofs_topological(V.sub(component), 0, verts)
            return dolfinx.fem.dirichletbc(zero, dofs, V.sub(component))

        for comp, marker, what in ((2, lambda x: np.abs(x[2]) < tol, "z = 0"),
                                   (1, lambda x: np.abs(x[1]) < tol, "y = 0")):
            bc = vertex_bc(comp, marker, what)
            if bc is None:
                raise FEInputError(f"the mesh has no nodes on the plane {what}, needed for the "
                                   "symmetry conditions that remove rigid motion")
            bcs.append(bc)
        if self.ends == "fixed":
            facets = np.concatenate([tags.find(END_X0), tags.find(END_X1)])
            n = self.comm.allreduce(len(facets), op=MPI.SUM)
            if n == 0:
                raise FEInputError("the mesh has no end facets at x = min and x = max")
            dofs = dolfinx.fem.locate_dofs_topological(V.sub(0), fdim, facets)
            bcs.append(dolfinx.fem.dirichletbc(zero, dofs, V.sub(0)))
        else:
            xm = geom.x0 + 0.5 * geom.length
            bc = vertex_bc(0, lambda x: np.abs(x[0] - xm) < tol, "x = mid")
            if bc is None:
                # no mid cross-section: pin u_x at the input node nearest to (xm, Ri, 0)
                p = None
                if self.comm.rank == 0:
                    nodes = self.femesh.nodes
                    d = np.linalg.norm(nodes - np.array([xm, geom.inner_radius, 0.0]), axis=1)
                    p = nodes[np.argmin(d)]
                p = self.comm.bcast(p, root=0)
                bc = vertex_bc(0, lambda x: np.linalg.norm(x.T - p, axis=1) < tol, "pin")
            bcs.append(bc)
        return bcs

    # ------------------------------------------------------------------ linear solver
    def choose_linear(self):
        """The linear solver to use: ``options.linear``, or for "auto" on a serial
        ``tube_mesh`` mesh lagged_lu up to AUTO_GMG_DOFS dofs and gmg beyond, on other
        meshes lagged_lu up to AUTO_DIRECT_DOFS and gamg beyond."""
        lin = self.options.linear
        if lin not in LINEAR_SOLVERS:
            raise FEInputError(f"solver.linear must be one of {LINEAR_SOLVERS}, got {lin!r}")
        if lin == "gmg":
            tube_shape(self.femesh)            # FEInputError for a mesh that is not a tube_mesh
            if self.comm.size > 1:
                raise FEInputError(f"solver.linear = 'gmg' runs on one MPI rank, got "
                                   f"{self.comm.size}")
        if lin == "auto":
            if self.comm.size == 1 and _is_tube_mesh(self.femesh):
                lin = "lagged_lu" if self.num_dofs <= AUTO_GMG_DOFS else "gmg"
            else:
                lin = "lagged_lu" if self.num_dofs <= AUTO_DIRECT_DOFS else "gamg"
        return lin

    def _make_gmg(self):
        nr, nt, nx, _ = tube_shape(self.femesh)
        n_owned = self.V.dofmap.index_map.size_local
        constrained = np.zeros(3 * n_owned, dtype=bool)
        for bc in self.bcs:
            dofs = bc.dof_indices()[0]
            constrained[dofs[dofs < 3 * n_owned]] = True
        return TubeMultigrid(self.V.tabulate_dof_coordinates()[:n_owned], constrained,
                             (nr, nt, nx), self.femesh.geometry, self.femesh.tol,
                             coarse_dofs=self.options.gmg_coarse_dofs,
                             smoother=self.options.gmg_smoother)

    def _setup_ksp(self):
        ksp = self.ksp = PETSc.KSP().create(self.comm)
        ksp.setOperators(self.A)
        pc = ksp.getPC()
        self._rtol_max = 0.0
        o = self.options
        prefix = f"fe_models_{id(self)}_"
        ksp.setOptionsPrefix(prefix)
        opts = PETSc.Options()
        if self.linear == "mumps":
            ksp.setType("preonly")
            pc.setType("lu")
            pc.setFactorSolverType("mumps")
        else:
            ksp.setType("gmres")
            ksp.setPCSide(PETSc.PC.Side.RIGHT)
            ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            # lagged_lu: few, expensive Krylov iterations (see SolverSettings)
            few = self.linear == "lagged_lu"
            self._rtol_max = o.krylov_rtol_max or (1e-3 if few else 1e-2)
            ksp.setTolerances(rtol=self._rtol_max, atol=0.0,
                              max_it=o.krylov_max_it or (40 if few else 400))
            opts[f"{prefix}ksp_gmres_restart"] = 200
            if self.linear == "lagged_lu":
                pc.setType("lu")
                pc.setFactorSolverType("mumps")
            elif self.linear == "gamg":
                self.A.setNearNullSpace(_rigid_body_modes(self.V))
                pc.setType("gamg")
                for k, v in GAMG_OPTIONS.items():
                    opts[prefix + k] = v
            else:
                self._gmg = self._make_gmg()
                self._gmg.configure(pc, prefix)
        for k, v in o.petsc_options.items():
            opts[prefix + k] = v
        if self.linear != "mumps" or o.petsc_options:
            ksp.setFromOptions()
        self._need_pc = True
        self._want_pc = False
        self._its_after_setup = None
        # (local u, pressure MPa) of the Jacobians the preconditioner was built from: the
        # first build (the factorisation's analysis) and the latest (restart_state)
        self._pc_sources = []

    # ------------------------------------------------------------------ Newton
    def _residual(self):
        b = self.b
        with b.localForm() as loc:
            loc.set(0.0)
        compat.assemble_vector(b, self.R)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        compat.set_bc(b, self.bcs, compat.petsc_vec(self.u), -1.0)
        return b.norm()

    def _jacobian(self):
        self.A.zeroEntries()
        compat.assemble_matrix(self.A, self.a, self.bcs)
        self.A.assemble()

    def _linear_solve(self, rtol):
        ksp, pc = self.ksp, self.ksp.getPC()
        if self.linear != "mumps":
            ksp.setTolerances(rtol=rtol)
            pc.setReusePreconditioner(not self._need_pc)
        setup = self._need_pc or self.linear == "mumps"
        if self._need_pc and self.linear != "mumps":
            self._note_pc_source()
        ksp.solve(self.b, self.dx)
        its = ksp.getIterationNumber()
        reason = ksp.getConvergedReason()
        if self.linear != "mumps":
            if self._need_pc:
                self._its_after_setup = max(its, 1)
                self._need_pc = self._want_pc = False
            if self.linear == "lagged_lu":
                limit = self.options.lagged_max_its
                # a factorisation serves best when taken near a converged state: defer it
                if reason < 0 or its > 2 * limit:
                    self._need_pc = True
                elif its > limit:
                    self._want_pc = True
            else:
                limit = self.options.pc_rebuild_factor * self._its_after_setup + 5
                if reason < 0 or its > limit:
                    self._need_pc = True
        return its, reason, setup

    def _note_pc_source(self):
        """Remember the state whose Jacobian the preconditioner is about to be built from
        (all of them: a factorisation may depend on the ones before it, e.g. its reused
        analysis; a ramp builds a few)."""
        source = (self.u.x.array.copy(), float(self.pressure.value))
        self._pc_sources = self._pc_sources + [source]

    def restart_state(self):
        """What a restarted ramp needs besides u (``restore``): the preconditioner's flags
        and source states, the Newton counters and the iteration log. Arrays are this
        rank's local dof values."""
        return {"need_pc": self._need_pc, "want_pc": self._want_pc,
                "its_after_setup": self._its_after_setup,
                "pc_sources": [(u.copy(), p) for u, p in self._pc_sources],
                "newton_iterations": self.newton_iterations, "cutbacks": self.cutbacks,
                "iteration_log": [dict(r) for r in self.iteration_log]}

    def restore(self, u_local, state):
        """Set u (this rank's local dof values) and the solver state of ``restart_state``.
        The preconditioner is rebuilt from the same Jacobians as before, in the same order,
        so the restarted ramp repeats the uninterrupted one bit for bit."""
        for u_src, p_src in state["pc_sources"]:
            self.u.x.array[:] = u_src
            self.pressure.value = PETSc.ScalarType(p_src)
            self._jacobian()
            self.ksp.getPC().setReusePreconditioner(False)
            self.ksp.setUp()
        self._pc_sources = [(u.copy(), p) for u, p in state["pc_sources"]]
        self.u.x.array[:] = u_local
        self.u.x.scatter_forward()
        self._need_pc, self._want_pc = state["need_pc"], state["want_pc"]
        self._its_after_setup = state["its_after_setup"]
        self.newton_iterations, self.cutbacks = state["newton_iterations"], state["cutbacks"]
        self.iteration_log = [dict(r) for r in state["iteration_log"]]

    def timing_summary(self):
        """Totals over the Newton iterations so far (seconds, counts)."""
        log = self.iteration_log
        setups = [r for r in log if r["pc_setup"]]
        reuse = [r for r in log if not r["pc_setup"]]
        return {
            "newton_iterations_logged": len(log),
            "residual_s": sum(r["residual_s"] for r in log),
            "jacobian_s": sum(r["jacobian_s"] for r in log),
            "linear_solve_s": sum(r["solve_s"] for r in log),
            "krylov_iterations": sum(r["krylov_iterations"] for r in log),
            "preconditioner_setups": len(setups),
            "solve_with_setup_s": sum(r["solve_s"] for r in setups),
            "solve_reusing_s": sum(r["solve_s"] for r in reuse),
            "krylov_iterations_reusing": sum(r["krylov_iterations"] for r in reuse),
        }

    def newton(self, load_factor, pressure_mpa):
        """Solve at one load level from the current u; returns the iteration count."""
        o = self.options
        self.pressure.value = PETSc.ScalarType(pressure_mpa)
        tol = max(o.newton_atol, o.newton_rtol * self.unit_load_norm * abs(pressure_mpa))
        uvec = compat.petsc_vec(self.u)
        r_prev = None
        eta = rtol_max = self._rtol_max
        for it in range(o.max_newton_iterations + 1):
            t0 = time.perf_counter()
            r = self._residual()
            if _DEBUG and self.comm.rank == 0:
                print(f"    newton {it}: |R| = {r:.3e} (tol {tol:.1e}) eta {eta:.1e}", flush=True)
            if not math.isfinite(r):
                raise _NewtonFailure("residual is not finite (inverted cells?)")
            if r <= tol:
                return it
            if it == o.max_newton_iterations:
                raise _NewtonFailure(f"no convergence in {it} Newton iterations "
                                     f"(residual {r:.3e}, tolerance {tol:.3e})")
            if r_prev is not None and r > 1e4 * r_prev:
                raise _NewtonFailure("Newton diverges")
            if it == 0:
                r0 = r
            if self._want_pc and r <= o.lagged_defer_ratio * r0:
                self._need_pc = True
            t1 = time.perf_counter()
            self._jacobian()
            t2 = time.perf_counter()
            # Eisenstat-Walker (choice 2) forcing term, not tighter than needed
            if r_prev is not None:
                eta_new = 0.9 * (r / r_prev) ** 2
                if 0.9 * eta * eta > 0.1:
                    eta_new = max(eta_new, 0.9 * eta * eta)
                eta = eta_new
            eta = min(rtol_max, max(eta, 0.5 * tol / r, o.krylov_rtol_min))
            its, reason, setup = self._linear_solve(eta)
            t3 = time.perf_counter()
            self.iteration_log.append({"residual_s": t1 - t0, "jacobian_s": t2 - t1,
                                       "solve_s": t3 - t2, "krylov_iterations": its,
                                       "pc_setup": bool(setup), "residual": r})
            if reason < 0 and self.linear == "mumps":
                raise _NewtonFailure(f"linear solver failed (reason {reason})")
            uvec.axpy(-1.0, self.dx)
            self.u.x.scatter_forward()
            r_prev = r
        raise AssertionError("unreachable")

    def pressurize(self, pressure_mpa, load_steps, max_cutbacks, on_step=None, start=None):
        """Ramp the lumen pressure to ``pressure_mpa`` in ``load_steps`` equal steps.

        ``on_step(record, u)`` is called after every converged nominal step; the ramp's
        position after it is ``self.ramp_position`` = (step, load factor, cutback level).
        ``start``: such a position to continue from (u and the solver state restored by
        ``restore``); None starts at the reference. Returns the list of StepRecord
        (without the reference state, and without the steps before ``start``).
        """
        uvec = compat.petsc_vec(self.u)
        saved = uvec.duplicate()
        t = 0.0
        nominal = 1.0 / load_steps
        records = []
        level = 0                         # current number of halvings of the nominal step
        first = 1
        if start is None:
            self.newton_iterations = 0
            self.cutbacks = 0
        else:
            first, t, level = start[0] + 1, start[1], start[2]
        for k in range(first, load_steps + 1):
            target = k / load_steps if k < load_steps else 1.0
            step_its, step_cuts = 0, 0
            while t < target - 1e-14:
                dt = min(nominal / 2 ** level, target - t)
                uvec.copy(saved)
                try:
                    its = self.newton(t + dt, (t + dt) * pressure_mpa)
                except _NewtonFailure as exc:
                    saved.copy(uvec)
                    self.u.x.scatter_forward()
                    self._need_pc = True
                    self.cutbacks += 1
                    step_cuts += 1
                    if level >= max_cutbacks:
                        p_ok = t * pressure_mpa
                        raise ConvergenceError(
                            f"Newton failed at pressure {(t + dt) * pressure_mpa * 1e3:.4g} kPa "
                            f"after {level} cutbacks ({exc}); reached {p_ok * 1e3:.4g} of "
                            f"{pressure_mpa * 1e3:.4g} kPa (load factor {t:.4g}): increase "
                            f"loading.load_steps or loading.max_cutbacks, or lower the "
                            f"pressure", load_factor=t, pressure_mpa=p_ok) from None
                    level += 1
                    continue
                self.newton_iterations += its
                step_its += its
                t += dt
                if level > 0 and its <= 4:
                    level -= 1            # grow the step back after an easy success
            rec = StepRecord(load=target, pressure_mpa=target * pressure_mpa,
                             newton_iterations=step_its, cutbacks=step_cuts)
            records.append(rec)
            self.ramp_position = (k, t, level)
            if on_step is not None:
                on_step(rec, self.u)
        saved.destroy()
        return records

    # ------------------------------------------------------------------ post-processing
    def cylindrical_stress_fields(self):
        """The cell-centre Cauchy stress in cylindrical components about the x axis at the
        current u: six DG0 functions (MPa) ``CYLINDRICAL_COMPONENTS`` (r radial, t
        circumferential, x axial; bases at the deformed cell centre). Compiled on first use."""
        if self._cylindrical is None:
            X = ufl.SpatialCoordinate(self.mesh) + self.u
            r = ufl.sqrt(X[1] * X[1] + X[2] * X[2])
            e = {"r": ufl.as_vector([0.0, X[1] / r, X[2] / r]), "t": ufl.as_vector([0.0, -X[2] / r, X[1] / r]),
                 "x": ufl.as_vector([1.0, 0.0, 0.0])}
            parts = [ufl.dot(e[a], ufl.dot(self._cauchy, e[b])) for a, b in CYLINDRICAL_COMPONENTS]
            space = compat.vector_dg0_space(self.mesh, len(parts))
            fields = [dolfinx.fem.Function(compat.scalar_dg0_space(self.mesh), name=f"stress_{n}_mpa")
                      for n in CYLINDRICAL_COMPONENTS]
            self._cylindrical = (compat.expression(ufl.as_vector(parts), [[0.5, 0.5, 0.5]]),
                                 dolfinx.fem.Function(space), fields)
        expr, packed, fields = self._cylindrical
        packed.interpolate(expr)
        values = packed.x.array.reshape(-1, len(fields))   # DG0: the same cell dofs in both spaces
        for k, f in enumerate(fields):
            f.x.array[:] = values[:, k]
        return fields

    def cell_fields(self):
        """Interpolate the cell-centre Cauchy stress and deformed centre (DG0)."""
        self.sigma.interpolate(self._sigma_expr)
        self.centre.interpolate(self._centre_expr)
        return self.sigma, self.centre
