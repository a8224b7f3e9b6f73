"""Augmented-Lagrangian preconditioner for the nearly incompressible Jacobian (``al_gamg``).

The volumetric energy is integrated with one point per cell (``material``), so its part
of the Jacobian is, per cell c (one-point weight w_c, kappa_c = 2 / D1_c, J_c and F_c at
the cell centre),

    kappa_c w_c dJ_c[du] dJ_c[v]  +  kappa_c (J_c - 1) w_c d2J_c[du, v],
    dJ_c[du] = J_c F_c^-T : grad du.

With B the (cells x dofs) matrix with rows w_c dJ_c/du (a DG0 test function q:
b(du, q) = int q J F^-T : grad du dx on the same one-point rule) and
D = diag((kappa_c - gamma_c) / w_c), gamma_c = ``gamma`` x mu_c (mu_c = 2 C10 of the
cell), K du = r is equivalent to the mixed system (p = D B du, a cell pressure)

    [ K - B^T D B   B^T ] [du]   [r]
    [     D B       -I  ] [p ] = [0]

(exact, also with the Dirichlet conditions: K is assembled with them, constrained rows and
columns zeroed and 1 on the diagonal, B with the constrained columns zeroed). Its
conditioning does not grow with kappa. The preconditioner of the outer Krylov solve
(FGMRES on K itself, true residual norm) is an inner GMRES solve of this mixed system to
the outer relative tolerance, right-preconditioned by the block lower-triangular matrix

    [ A_gamma    0  ]
    [  D B      -S  ],    S = diag(1 + d_c theta w_c / (mu_c + gamma_c)),  d_c = D_cc,

with one GAMG V-cycle (rigid-body near-nullspace) for A_gamma, the Jacobian with kappa
replaced by gamma in the volumetric term (K minus the assembled Hessian of
(kappa - gamma)/2 (J - 1)^2 on the one-point rule: a moderately compressible operator on
which smoothed-aggregation AMG works, unlike on K), and S the diagonal of the Schur
complement I + D B A^-1 B^T with B A^-1 B^T replaced by theta x the pressure mass
matrix / (mu + gamma). Per inner iteration: one V-cycle, one product with K, three with
B or B^T. The u-part of the inner solution is the preconditioned vector; the outer FGMRES
checks the true residual of K, so the linear solve is of the exact Jacobian whatever the
inner accuracy.

Measured (results/benchmarks_fe_al.json: first load step of the default scene, fixed
ends, kappa/mu = 1000, gamma = 10 mu, theta = 2, 4,320 ... 257,712 dofs): 37, 49, 68, 85,
120, 130 inner iterations per Newton iteration, 0.17 ... 53 s per Newton iteration, fitted
exponent 1.41 (lagged_lu in the same run: 1.42, 0.045 ... 15 s, i.e. 3.5-7x faster), peak
memory 1.65 GiB against lagged_lu's 6.3 GiB at 257,712 dofs; same inner radius to 1e-12 mm.
Why the iterations grow (converged first-step Jacobian): the inner solve needs 26 / 50 /
33 iterations to reduce the residual of K by 1e-3 at 4,320 / 28,224 / 63,936 dofs, and
15 / 30 / 20 even with an exact LU of A_gamma, i.e. the diagonal Schur complement is the
main limit. The spectrum of
S^-1 (I + D B A^-1 B^T) (dense, 2,304 cells) lies mostly in [0.26, 0.55] with ~1 % of
the eigenvalues below 0.1 (down to 0.013): the near-checkerboard pressure modes of Q1-P0
(B^T p ~ 0), whose number grows with the mesh. A sparse I + D B diag(A)^-1 B^T or a
nodal-averaging Schur complement did not do better (29 and 58+ iterations against 30 at
28,224 dofs with the exact LU). Larger gamma narrows the Schur spectrum but makes the AMG
worse (gamma = 100 or 300 mu: 2-4x more iterations); gamma = 5 mu: 1.5x more. The simpler
Woodbury form (K^-1 ~ M - M B^T S^-1 B M, M a V-cycle) was rejected: its spectrum
spreads like (kappa - gamma) / (mu + gamma) times the V-cycle's error (60-200 GMRES
iterations of 2 V-cycles each at 4,320 dofs). With the geometric term kappa (J - 1) d2J
kept whole in the AMG operator (A_gamma = K - B^T D B), every inner solve after the first
hit its iteration limit at kappa/mu = 1e4 (2 load steps, free ends); with the gamma
Jacobian the same case converges, after 1-2 cutbacks (lagged_lu needs none).

Lagging: the AMG of A_gamma is built when the solver asks (first solve, inner iteration
count grown, failed solve); K and B are current in every solve, so the mixed operator is
always exactly equivalent to the current Jacobian and only the V-cycle is lagged.
"""

from __future__ import annotations

import numpy as np
import ufl
from petsc4py import PETSc

import dolfinx.fem

from . import compat


class AugmentedLagrangianPC:
    """petsc4py python-PC context (``apply``) of the preconditioner described above.

    ``u``: the displacement Function; ``du``, ``v``: trial and test functions of its
    space; ``F``, ``J``: the UFL kinematics of ``u``; ``dx_vol``: the volumetric
    (one-point) measure;
    ``Q``: the DG0 space whose dof order ``kappa`` and ``mu`` (per cell, owned and ghost)
    follow; ``bcs``: the Dirichlet conditions of the Jacobian; ``gamma`` (x mu),
    ``theta``: see the module docstring; ``amg_options``: {option: value} of the GAMG of
    A_gamma, set under ``prefix``; ``inner_max_it``: iteration limit of the inner solve.
    """

    def __init__(self, u, du, v, F, J, dx_vol, Q, bcs, kappa, mu, gamma, theta,
                 near_nullspace, prefix, amg_options, inner_max_it=300,
                 jit_options=None):
        comm = Q.mesh.comm
        self.bcs = bcs
        q = ufl.TestFunction(Q)
        mu = np.asarray(mu, dtype=float)
        gam = gamma * mu
        # gamma >= kappa: nothing to take out (A_gamma = K, plain AMG in the u-block)
        kmg = np.maximum(np.asarray(kappa, dtype=float) - gam, 0.0)
        self.kappa_minus_gamma = dolfinx.fem.Function(Q, name="kappa_minus_gamma")
        self.kappa_minus_gamma.x.array[:] = kmg
        dJ_du = J * ufl.inner(ufl.inv(F).T, ufl.grad(du))
        dJ_v = J * ufl.inner(ufl.inv(F).T, ufl.grad(v))
        d2J = ufl.derivative(dJ_v, u, du)        # second variation of J
        # M: Hessian of (kappa - gamma)/2 (J - 1)^2 on the one-point rule; A_gamma = K - M
        # is formed by matrix algebra (K is assembled anyway). One form "jacobian - m"
        # assembles the same matrix to round-off (tests/test_fe_forms.py; a session-4
        # suspicion of a mixed-quadrature-degree error did not reproduce)
        self.m_form = compat.form(self.kappa_minus_gamma * (dJ_du * dJ_v + (J - 1.0) * d2J)
                                  * dx_vol, jit_options)
        self.b_form = compat.form(q * dJ_du * dx_vol, jit_options)
        w = compat.assemble_vector(compat.form(q * dx_vol))   # one-point weights w_c
        w.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        n = w.getLocalSize()
        wa = w.getArray(readonly=True).copy()
        d = kmg[:n] / wa
        self.d = w.duplicate()
        self.d.setArray(d)
        self.s_inv = w.duplicate()
        self.s_inv.setArray(1.0 / (1.0 + d * theta * wa / (mu[:n] + gam[:n])))
        w.destroy()

        self.near_nullspace = near_nullspace
        self.A = None                       # A_gamma at the last rebuild (AMG operator)
        self.K = None
        self.M = compat.create_matrix(self.m_form, "aij")
        self.B = compat.create_matrix(self.b_form)
        self.amg = PETSc.PC().create(comm)
        self.amg.setOptionsPrefix(prefix + "amg_")
        opts = PETSc.Options()
        for k, val in amg_options.items():
            opts[prefix + "amg_" + k] = val
        self.amg.setType("gamg")
        self.amg.setFromOptions()

        # composite (du, p) vectors: on each rank the owned dofs, then the owned cells
        nu, nc = self.B.getLocalSize()[1], self.B.getLocalSize()[0]
        self._xm = PETSc.Vec().createMPI((nu + nc, PETSc.DECIDE), comm=comm)
        start = self._xm.getOwnershipRange()[0]
        self._isu = PETSc.IS().createStride(nu, start, 1, comm=comm)
        self._isp = PETSc.IS().createStride(nc, start + nu, 1, comm=comm)
        self._bm = self._xm.duplicate()
        self._tu, self._tp = self.B.createVecs()          # (dofs, cells)
        self._tp2 = self._tp.duplicate()
        N = self._xm.getSizes()
        self._op = PETSc.Mat().createPython((N, N), _MixedOperator(self), comm=comm)
        self._op.setUp()
        inner = self.inner = PETSc.KSP().create(comm)
        inner.setOptionsPrefix(prefix + "inner_")
        inner.setOperators(self._op)
        inner.setType("gmres")
        inner.setGMRESRestart(200)
        inner.setPCSide(PETSc.PC.Side.RIGHT)
        inner.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        inner.getPC().setType(PETSc.PC.Type.PYTHON)
        inner.getPC().setPythonContext(_BlockTriangular(self))
        inner.setTolerances(rtol=1e-2, atol=0.0, max_it=inner_max_it)
        self.inner_rtol = 1e-2
        self.inner_iterations = 0           # since the last reset (per linear solve)
        self.inner_failures = 0

    # -- called by the solver
    def update(self, K, rebuild):
        """Before a solve: B at the current state; A_gamma = K - M and its AMG if
        ``rebuild`` (K: the assembled AIJ Jacobian with the BCs)."""
        self.K = K
        self.B.zeroEntries()
        compat.assemble_matrix(self.B, self.b_form, self.bcs)
        self.B.assemble()
        if rebuild:
            self.M.zeroEntries()
            compat.assemble_matrix(self.M, self.m_form, self.bcs, diagonal=0.0)
            self.M.assemble()
            if self.A is None:
                self.A = K.duplicate(copy=True)
                self.A.setNearNullSpace(self.near_nullspace)
            else:
                K.copy(self.A, PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            self.A.axpy(-1.0, self.M, PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
            self.amg.setOperators(self.A)
            self.amg.setUp()
        self.inner_iterations = 0
        self.inner_failures = 0

    # -- petsc4py python-PC interface of the outer solve
    def setUp(self, pc):
        pass

    def apply(self, pc, x, y):
        """y = u-part of an inner GMRES solve of the mixed system with right side (x, 0)."""
        b, xm = self._bm, self._xm
        bu = b.getSubVector(self._isu)
        x.copy(bu)
        b.restoreSubVector(self._isu, bu)
        bp = b.getSubVector(self._isp)
        bp.set(0.0)
        b.restoreSubVector(self._isp, bp)
        self.inner.setTolerances(rtol=self.inner_rtol)
        xm.set(0.0)
        self.inner.solve(b, xm)
        self.inner_iterations += self.inner.getIterationNumber()
        if self.inner.getConvergedReason() < 0:
            self.inner_failures += 1
        xu = xm.getSubVector(self._isu)
        xu.copy(y)
        xm.restoreSubVector(self._isu, xu)

    def destroy(self, pc=None):
        for obj in (self.inner, self._op, self.amg, self.A, self.M, self.B, self._xm,
                    self._bm, self._tu, self._tp, self._tp2, self.d, self.s_inv,
                    self._isu, self._isp):
            if obj is not None:
                obj.destroy()


class _MixedOperator:
    """y = [K - B^T D B, B^T; D B, -I] x (python Mat context)."""

    def __init__(self, ctx):
        self.c = ctx

    def mult(self, mat, x, y):
        c = self.c
        xu, xp = x.getSubVector(c._isu), x.getSubVector(c._isp)
        yu, yp = y.getSubVector(c._isu), y.getSubVector(c._isp)
        c.K.mult(xu, yu)
        c.B.mult(xu, c._tp)                    # B xu
        c._tp.pointwiseMult(c._tp, c.d)        # D B xu
        yp.waxpy(-1.0, xp, c._tp)              # D B xu - xp
        c._tp2.waxpy(-1.0, c._tp, xp)          # xp - D B xu
        c.B.multTranspose(c._tp2, c._tu)
        yu.axpy(1.0, c._tu)                    # K xu + B^T (xp - D B xu)
        x.restoreSubVector(c._isu, xu)
        x.restoreSubVector(c._isp, xp)
        y.restoreSubVector(c._isu, yu)
        y.restoreSubVector(c._isp, yp)


class _BlockTriangular:
    """y = [A_gamma, 0; D B, -S]^-1 x with one V-cycle for A_gamma (python PC context)."""

    def __init__(self, ctx):
        self.c = ctx

    def setUp(self, pc):
        pass

    def apply(self, pc, x, y):
        c = self.c
        xu, xp = x.getSubVector(c._isu), x.getSubVector(c._isp)
        yu, yp = y.getSubVector(c._isu), y.getSubVector(c._isp)
        c.amg.apply(xu, yu)
        c.B.mult(yu, c._tp)
        c._tp.pointwiseMult(c._tp, c.d)        # D B yu
        yp.waxpy(-1.0, xp, c._tp)              # D B yu - xp
        yp.pointwiseMult(yp, c.s_inv)          # S^-1 (D B yu - xp)
        x.restoreSubVector(c._isu, xu)
        x.restoreSubVector(c._isp, xp)
        y.restoreSubVector(c._isu, yu)
        y.restoreSubVector(c._isp, yp)
