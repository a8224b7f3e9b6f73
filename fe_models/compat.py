"""Every dolfinx-version-dependent call of the FE model, in one place.

Debian 12 ships dolfinx 0.5.2, Debian 13 ships 0.9; the rest of ``fe_models`` calls only
these wrappers (and the parts of the dolfinx API that are the same in both). What changed
between the two and is handled here:

* function spaces: ``VectorFunctionSpace``/``TensorFunctionSpace`` (0.5) vs
  ``functionspace(mesh, (family, degree, shape))`` (0.7+);
* the coordinate element of ``create_mesh``: ``ufl.VectorElement`` (0.5) vs
  ``basix.ufl.element(..., shape=(3,))`` (0.7+);
* dofmaps: ``AdjacencyList`` (0.5) vs 2-D ``numpy`` arrays (0.8+);
* a function's PETSc vector: ``u.vector`` (0.5) vs ``u.x.petsc_vec`` (0.8+);
* JIT options of ``fem.form``: ``jit_params``/``form_compiler_params`` (0.5) vs
  ``jit_options``/``form_compiler_options`` (0.6+);
* ``topology.original_cell_index``: one array (0.5) vs one array per cell type (0.9);
* the PETSc assembly helpers keep their names in ``dolfinx.fem.petsc`` in both, and
  ``set_bc``'s scale argument (``scale`` in 0.5, ``alpha`` in 0.9) is passed positionally.
"""

from __future__ import annotations

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.io
import dolfinx.mesh
import ufl
from petsc4py import PETSc

VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
ScalarType = PETSc.ScalarType

# PETSc assembly helpers (same names in dolfinx.fem.petsc in 0.5 and 0.9).
assemble_matrix = dolfinx.fem.petsc.assemble_matrix
assemble_vector = dolfinx.fem.petsc.assemble_vector
create_matrix = dolfinx.fem.petsc.create_matrix
create_vector = dolfinx.fem.petsc.create_vector
XDMFFile = dolfinx.io.XDMFFile


def hexahedron_domain():
    """The ufl.Mesh of a linear (trilinear) hexahedral mesh in 3-D."""
    if VERSION < (0, 7):
        return ufl.Mesh(ufl.VectorElement("Lagrange", ufl.hexahedron, 1))
    import basix.ufl

    return ufl.Mesh(basix.ufl.element("Lagrange", "hexahedron", 1, shape=(3,)))


def create_mesh(comm, cells, x):
    """Distribute a hex mesh given (on rank 0, empty elsewhere) in dolfinx vertex order."""
    cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 8)
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 3)
    return dolfinx.mesh.create_mesh(comm, cells, x, hexahedron_domain())


def vector_space(mesh, degree=1):
    if VERSION < (0, 7):
        return dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", degree))
    return dolfinx.fem.functionspace(mesh, ("Lagrange", degree, (mesh.geometry.dim,)))


def tensor_dg0_space(mesh):
    if VERSION < (0, 7):
        return dolfinx.fem.TensorFunctionSpace(mesh, ("DG", 0))
    d = mesh.geometry.dim
    return dolfinx.fem.functionspace(mesh, ("DG", 0, (d, d)))


def vector_dg0_space(mesh, dim=None):
    """Cell-wise constant vectors of length ``dim`` (default: the geometric dimension)."""
    dim = mesh.geometry.dim if dim is None else int(dim)
    if VERSION < (0, 7):
        return dolfinx.fem.VectorFunctionSpace(mesh, ("DG", 0), dim=dim)
    return dolfinx.fem.functionspace(mesh, ("DG", 0, (dim,)))


def scalar_dg0_space(mesh):
    if VERSION < (0, 7):
        return dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
    return dolfinx.fem.functionspace(mesh, ("DG", 0))


def form(ufl_form, jit_options=None):
    """Compile a UFL form; ``jit_options`` e.g. {"cffi_extra_compile_args": [...]}."""
    if not jit_options:
        return dolfinx.fem.form(ufl_form)
    if VERSION < (0, 6):
        return dolfinx.fem.form(ufl_form, jit_params=jit_options)
    return dolfinx.fem.form(ufl_form, jit_options=jit_options)


def expression(ufl_expr, points):
    return dolfinx.fem.Expression(ufl_expr, np.asarray(points, dtype=np.float64))


def _adjacency_to_array(adj, width):
    if isinstance(adj, np.ndarray):
        return adj.reshape(-1, width)
    return np.asarray(adj.array).reshape(-1, width)


def geometry_dofmap(mesh):
    """(cells incl. ghosts, 8) local geometry node indices of each cell."""
    return _adjacency_to_array(mesh.geometry.dofmap, 8)


def cell_dofs(V, width=8):
    """(cells incl. ghosts, width) local (block) dof indices of each cell: width 8 for a
    P1 space on hexahedra, 1 for DG0."""
    return _adjacency_to_array(V.dofmap.list, width)


def input_global_indices(mesh):
    """Input (generator/file) index of every local geometry node."""
    return np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)


def original_cell_index(mesh):
    """Input index of every local cell (owned first, then ghosts)."""
    idx = mesh.topology.original_cell_index
    if isinstance(idx, (list, tuple)):
        idx = idx[0]
    return np.asarray(idx, dtype=np.int64)


def petsc_vec(u):
    """The PETSc vector behind a dolfinx Function."""
    if VERSION < (0, 8):
        return u.vector
    return u.x.petsc_vec


def set_bc(b, bcs, x0=None, scale=1.0):
    dolfinx.fem.petsc.set_bc(b, bcs, x0, scale)


def exterior_facets(mesh):
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    return dolfinx.mesh.exterior_facet_indices(mesh.topology)
