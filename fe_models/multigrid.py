"""Geometric multigrid for the structured tube (``solver.linear = "gmg"``).

The Jacobian of the pressurised tube (Q1 displacement, volumetric penalty kappa on one
point per hex, kappa/mu up to 1e4) is nearly singular: kappa B^T D B dominates every
displacement that changes the cell volumes. Multigrid for such systems is robust when
the smoother's subspaces can represent the near-kernel of B, the (discretely)
volume-preserving fields, locally (Schoeberl; Lee, Wu, Xu, Zikatanov 2007). A smoother
acting on one vertex at a time (point-block Jacobi / Gauss-Seidel) cannot: 3 dofs against
8 cell constraints. This module therefore smooths with overlapping blocks of
``patch_size``^3 vertices (all 3 dofs; 3^3 vertices = 81 dofs against 64 cell
constraints, local kernel >= 17), exact LU on every block, applied additively inside two
Chebyshev steps (``smoother="chebyshev"``, the default) or as one multiplicative sweep
(``"multiplicative"``); ``"pbjacobi"`` (point blocks) is kept for comparison. The premise
did not carry the method: the patches make the iteration count independent of h at
kappa/mu = 1000 but not of kappa, whatever their size (see Measured below).

Hierarchy: the tube's structured (radial i, circumferential j, axial k) vertex grid is
coarsened by halving every cell count (rounded up; at least 1 cell, 4 around a full tube)
until a level has at most ``coarse_dofs`` dofs; the levels need not be nested (3 -> 2
radial cells). The prolongation from a coarse to a finer level is trilinear interpolation
in index space (fine vertex (i, j, k) of an (nr, nt, nx) grid sits at (i nr_c / nr,
j nt_c / nt, k nx_c / nx) of the coarse grid, periodic in j for a full tube), the same
for the three Cartesian displacement components. Rows of constrained (Dirichlet) fine
dofs are zero; a coarse dof that coincides with a constrained fine dof (weight 1) is
constrained too and removed from the coarse space, so each coarse level holds only free
dofs and the Galerkin operators P^T A P (PETSc PCMG, ``pc_mg_galerkin``) stay nonsingular
(``"pbjacobi"`` keeps them, for 3 x 3 point blocks on every level: no column of P is empty).
Coarsest level: MUMPS LU. V-cycle, used as the right preconditioner of GMRES.

Serial only (one MPI rank): the index maps and patches are built from the local dofs.

Behaviour (docs/fe_models.md, results/benchmarks.md): the GMRES iteration count is flat
under h-refinement at kappa/mu = 1000 (about 17-20 per Newton iteration) but grows with
kappa (7, 14, 32, 65 iterations for kappa/mu = 10 ... 1e4 at 9k dofs), whatever the block
size: the coarse trilinear spaces must satisfy the volume constraints of all fine cells
below them and lock. A kernel-preserving coarse space (a stable mixed or
divergence-conforming discretisation) would be needed for robustness in kappa.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import scipy.sparse as sp
from petsc4py import PETSc

from .errors import FEInputError

_TUBE_SOURCE = re.compile(r"^tube (\d+)x(\d+)x(\d+) \((full|quarter)\)$")


def tube_shape(femesh):
    """(n_radial, n_circumferential, n_axial, sector) of a mesh made by ``tube_mesh``.

    ``femesh.source`` is the only place an FEMesh records its structure; any other mesh
    (read from a file) is an FEInputError.
    """
    m = _TUBE_SOURCE.match(str(femesh.source))
    if m is None:
        raise FEInputError("solver.linear = 'gmg' needs a structured tube mesh (mesh.n_radial,"
                           f" n_circumferential, n_axial), got {femesh.source!r}")
    return int(m.group(1)), int(m.group(2)), int(m.group(3)), m.group(4)


@dataclasses.dataclass
class _Grid:
    """Structured vertex grid of one level: ``shape`` = cells (nr, nt, nx)."""
    shape: tuple
    periodic: bool

    @property
    def nodes_1d(self):
        nr, nt, nx = self.shape
        return nr + 1, (nt if self.periodic else nt + 1), nx + 1

    @property
    def num_nodes(self):
        a, b, c = self.nodes_1d
        return a * b * c

    def coarsen(self):
        nr, nt, nx = self.shape
        return _Grid((max(1, math.ceil(nr / 2)),
                      max(4 if self.periodic else 1, math.ceil(nt / 2)),
                      max(1, math.ceil(nx / 2))), self.periodic)


def _interp_1d(nf, nc, periodic):
    """(fine nodes, coarse nodes) linear interpolation along one index axis (nf, nc cells)."""
    nfn, ncn = (nf, nc) if periodic else (nf + 1, nc + 1)
    s = np.arange(nfn) * (nc / nf)
    ic = np.minimum(np.floor(s + 1e-12).astype(np.int64), nc - 1)
    t = s - ic
    t[np.abs(t) < 1e-12] = 0.0
    t[np.abs(t - 1.0) < 1e-12] = 1.0
    i1 = (ic + 1) % nc if periodic else ic + 1
    rows = np.concatenate([np.arange(nfn), np.arange(nfn)])
    cols = np.concatenate([ic % ncn, i1])
    m = sp.csr_matrix((np.concatenate([1.0 - t, t]), (rows, cols)), shape=(nfn, ncn))
    m.eliminate_zeros()
    return m


def _node_prolongation(fine, coarse):
    """(fine.num_nodes, coarse.num_nodes) scalar trilinear interpolation, structured order
    (node id = (k n_theta_nodes + j) n_r_nodes + i)."""
    pr = _interp_1d(fine.shape[0], coarse.shape[0], False)
    pt = _interp_1d(fine.shape[1], coarse.shape[1], fine.periodic)
    px = _interp_1d(fine.shape[2], coarse.shape[2], False)
    return sp.kron(px, sp.kron(pt, pr)).tocsr()


def _blocks_1d(n_nodes, size, stride, periodic):
    """[(covered, owned)] vertex indices along one axis: blocks of ``size`` vertices
    starting every ``stride`` vertices (owned: the ``stride`` vertices of the block's
    lattice point, a partition)."""
    o = (size - stride) // 2
    out = []
    for m in range(math.ceil(n_nodes / stride)):
        cov = np.arange(m * stride - o, m * stride - o + size)
        cov = np.unique(cov % n_nodes) if periodic else cov[(cov >= 0) & (cov < n_nodes)]
        out.append((cov, np.arange(m * stride, min(m * stride + stride, n_nodes))))
    return out


def _patches(grid, size, stride, dof_of):
    """Vertex-block subdomains of one level as (covered, owned) lists of int32 dof arrays.

    ``dof_of``: (3 grid.num_nodes,) level dof of every structured dof (3 node + component),
    -1 for a dof removed from the level (constrained coarse dof).
    """
    a, b, c = grid.nodes_1d
    cov_all, own_all = [], []
    for cx, ox in _blocks_1d(c, size, stride, False):
        for ct, ot in _blocks_1d(b, size, stride, grid.periodic):
            for cr, orr in _blocks_1d(a, size, stride, False):
                pair = []
                for x, t, r in ((cx, ct, cr), (ox, ot, orr)):
                    K, J, I = np.meshgrid(x, t, r, indexing="ij")
                    nid = ((K * b + J) * a + I).ravel()
                    d = dof_of[(3 * nid[:, None] + np.arange(3)).ravel()]
                    pair.append(np.sort(d[d >= 0]).astype(PETSc.IntType))
                if pair[0].size:
                    cov_all.append(pair[0])
                    own_all.append(pair[1])
    return cov_all, own_all


class TubeMultigrid:
    """Hierarchy, prolongations and smoother patches of a structured tube; configures a
    PETSc PC as a geometric V-cycle (PCMG, Galerkin coarse operators).

    ``dof_coordinates``: (n_nodes, 3) reference coordinates (mm) of the displacement
    space's nodes, in the order of its dofs (dof 3 n + c is component c of node n);
    ``constrained``: (3 n_nodes,) bool, Dirichlet dofs (identity rows of the Jacobian);
    ``shape``: (n_radial, n_circumferential, n_axial) cells; ``geometry``: the
    TubeGeometry (radii, length, x0 in mm; sector); ``tol``: coordinate tolerance (mm).
    ``patch_size``/``patch_stride``: vertices per block edge / block spacing (vertices);
    ``coarse_dofs``: the coarsest level has at most this many dofs (or cannot be coarsened);
    ``smoother``: see ``configure``.
    """

    SMOOTHERS = ("chebyshev", "multiplicative", "pbjacobi")

    def __init__(self, dof_coordinates, constrained, shape, geometry, tol, patch_size=3,
                 patch_stride=2, coarse_dofs=3000, smoother="chebyshev"):
        if smoother not in self.SMOOTHERS:
            raise FEInputError(f"solver.gmg_smoother must be one of {self.SMOOTHERS}, "
                               f"got {smoother!r}")
        if isinstance(coarse_dofs, bool) or not isinstance(coarse_dofs, int) or coarse_dofs <= 0:
            raise FEInputError(f"solver.gmg_coarse_dofs must be a positive integer, "
                               f"got {coarse_dofs!r}")
        self.smoother = smoother
        self.patch_size, self.patch_stride = int(patch_size), int(patch_stride)
        periodic = geometry.sector == "full"
        fine = _Grid(tuple(int(n) for n in shape), periodic)
        x = np.asarray(dof_coordinates, dtype=np.float64)
        constrained = np.asarray(constrained, dtype=bool)
        if x.shape != (fine.num_nodes, 3) or constrained.shape != (3 * fine.num_nodes,):
            raise FEInputError(f"solver.linear = 'gmg': the mesh nodes are not the vertices "
                               f"of a structured {shape[0]}x{shape[1]}x{shape[2]} tube "
                               f"({x.shape[0]} nodes, expected {fine.num_nodes})")
        sid = self._structured_ids(x, fine, geometry, tol)
        # fine level: dof of structured dof s is 3 node(s) + c
        node_of = np.empty(fine.num_nodes, dtype=np.int64)
        node_of[sid] = np.arange(fine.num_nodes)
        dof_of = (3 * node_of[:, None] + np.arange(3)).ravel()
        #: levels fine -> coarse: dicts with grid, n (level dofs), dof_of
        #: (3 num_nodes,) level dof of every structured dof, and (except the coarsest)
        #: P: (n, n_coarser) scipy CSR prolongation from the next coarser level
        self.levels = [dict(grid=fine, n=3 * fine.num_nodes, dof_of=dof_of,
                            constrained=constrained)]
        grid = fine
        while self.levels[-1]["n"] > coarse_dofs:
            coarse = grid.coarsen()
            if coarse.shape == grid.shape:
                break
            lev = self.levels[-1]
            pn = _node_prolongation(grid, coarse)                  # structured ids
            p3 = sp.kron(pn, sp.identity(3), format="csr")         # structured dofs
            # structured dofs that are constrained or removed on this level
            keep = lev["dof_of"] >= 0
            cons_s = ~keep
            cons_s[keep] = lev["constrained"][lev["dof_of"][keep]]
            # coarse dofs coinciding with such a dof are constrained (removed)
            coo = p3.tocoo()
            hit = (np.abs(coo.data - 1.0) < 1e-12) & cons_s[coo.row]
            ccons = np.zeros(p3.shape[1], dtype=bool)
            if self.smoother != "pbjacobi":
                ccons[coo.col[hit]] = True
            # pbjacobi keeps every coarse dof (3 per vertex: point blocks on every level);
            # the coarse operators stay nonsingular because no column of P is empty
            # rows to the level's dof numbering (removed dofs have no row)
            rows = np.empty(lev["n"], dtype=np.int64)
            rows[lev["dof_of"][keep]] = np.flatnonzero(keep)
            p3 = p3[rows]
            free = np.flatnonzero(~ccons)
            p = sp.diags((~lev["constrained"]).astype(np.float64)) @ p3[:, free]
            p = p.tocsr()
            p.eliminate_zeros()
            cdof_of = np.full(3 * coarse.num_nodes, -1, dtype=np.int64)
            cdof_of[free] = np.arange(free.size)
            lev["P"] = p
            self.levels.append(dict(grid=coarse, n=int(free.size), dof_of=cdof_of,
                                    constrained=np.zeros(free.size, dtype=bool)))
            grid = coarse
        for lev in self.levels[:-1] if self.smoother != "pbjacobi" else []:
            lev["patches"] = _patches(lev["grid"], self.patch_size, self.patch_stride,
                                      lev["dof_of"])

    @staticmethod
    def _structured_ids(x, grid, geometry, tol):
        """(n_nodes,) structured node id of every node; FEInputError if the nodes are not
        the vertices of the structured tube."""
        nr, nt, nx = grid.shape
        r = np.hypot(x[:, 1], x[:, 2])
        theta = np.arctan2(x[:, 2], x[:, 1])
        if grid.periodic:
            theta = np.mod(theta, 2.0 * np.pi)
            span = 2.0 * np.pi
        else:
            span = 0.5 * np.pi
        fr = (r - geometry.inner_radius) / (geometry.outer_radius - geometry.inner_radius) * nr
        ft = theta / span * nt
        fx = (x[:, 0] - geometry.x0) / geometry.length * nx
        i, j, k = np.rint(fr), np.rint(ft), np.rint(fx)
        # tolerance in index units: the coordinate tolerance over the smallest spacing
        h = min((geometry.outer_radius - geometry.inner_radius) / nr,
                geometry.inner_radius * span / nt, geometry.length / nx)
        eps = max(1e-6, 10.0 * tol / h)
        ok = (np.abs(fr - i) < eps) & (np.abs(ft - j) < eps) & (np.abs(fx - k) < eps)
        a, b, c = grid.nodes_1d
        i, k = i.astype(np.int64), k.astype(np.int64)
        j = j.astype(np.int64) % b if grid.periodic else j.astype(np.int64)
        ok &= (i >= 0) & (i < a) & (j >= 0) & (j < b) & (k >= 0) & (k < c)
        sid = (k * b + j) * a + i
        if not ok.all() or np.unique(sid).size != sid.size:
            raise FEInputError("solver.linear = 'gmg': the mesh nodes are not the vertices of "
                               f"a structured {nr}x{nt}x{nx} tube")
        return sid

    @property
    def level_dofs(self):
        """Dofs per level, fine to coarse."""
        return [lev["n"] for lev in self.levels]

    def configure(self, pc, prefix):
        """Make ``pc`` (its operator: the fine Jacobian, AIJ) this V-cycle, with PETSc
        options under ``prefix`` (the KSP's). Smoother (``self.smoother``):
        "chebyshev": two Chebyshev steps (bounds 0.1 and 1.1 x the largest eigenvalue,
        estimated by GMRES at set-up) preconditioned by the additive vertex-block Schwarz
        method; "multiplicative": one Richardson step with one multiplicative sweep of
        the blocks (restricted); LU on every block. "pbjacobi": two Chebyshev steps with
        3 x 3 point-block Jacobi. MUMPS LU on the coarsest level."""
        opts = PETSc.Options()
        nl = len(self.levels)
        common = {"pc_mg_galerkin": "both", "mg_levels_pc_type": "asm",
                  "mg_levels_sub_ksp_type": "preonly", "mg_levels_sub_pc_type": "lu",
                  "mg_coarse_ksp_type": "preonly", "mg_coarse_pc_type": "lu",
                  "mg_coarse_pc_factor_mat_solver_type": "mumps"}
        if self.smoother == "chebyshev":
            common.update({"mg_levels_ksp_type": "chebyshev", "mg_levels_ksp_max_it": 2,
                           "mg_levels_ksp_chebyshev_esteig": "0,0.1,0,1.1",
                           "mg_levels_pc_asm_type": "basic"})
        elif self.smoother == "pbjacobi":
            common.update({"mg_levels_ksp_type": "chebyshev", "mg_levels_ksp_max_it": 2,
                           "mg_levels_ksp_chebyshev_esteig": "0,0.1,0,1.1",
                           "mg_levels_pc_type": "pbjacobi"})
        else:
            common.update({"mg_levels_ksp_type": "richardson", "mg_levels_ksp_max_it": 1,
                           "mg_levels_pc_asm_type": "restrict",
                           "mg_levels_pc_asm_local_type": "multiplicative"})
        for k, v in common.items():
            opts[prefix + k] = v
        pc.setType("mg")
        pc.setMGLevels(nl)
        pc.setMGType(PETSc.PC.MGType.MULTIPLICATIVE)
        pc.setMGCycleType(PETSc.PC.MGCycleType.V)
        self._mats = []
        for petsc_level in range(1, nl):
            p = self.levels[nl - 1 - petsc_level]["P"]     # into PETSc level petsc_level
            p.sort_indices()
            bs = 3 if self.smoother == "pbjacobi" else 1
            csr = (p.indptr.astype(PETSc.IntType), p.indices.astype(PETSc.IntType), p.data)
            mat = PETSc.Mat().createAIJ(size=p.shape, bsize=bs, csr=csr, comm=PETSc.COMM_SELF)
            self._mats.append(mat)
            pc.setMGInterpolation(petsc_level, mat)
        pc.setFromOptions()
        for petsc_level in range(1 if self.smoother != "pbjacobi" else nl, nl):
            cov, own = self.levels[nl - 1 - petsc_level]["patches"]
            spc = pc.getMGSmoother(petsc_level).getPC()
            spc.setType("asm")
            spc.setASMLocalSubdomains(len(cov), [PETSc.IS().createGeneral(c) for c in cov],
                                      [PETSc.IS().createGeneral(o) for o in own])
