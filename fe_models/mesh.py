"""Hexahedral meshes of the artery: the structured tube and meshes read from files.

Everything is built on rank 0 as plain arrays in the *input order* (the order that
``fe_history.h5`` keeps) and then handed to dolfinx, which partitions and renumbers.
Cells are always in dolfinx's tensor-product vertex order::

    v0 (0,0,0)  v1 (1,0,0)  v2 (0,1,0)  v3 (1,1,0)
    v4 (0,0,1)  v5 (1,0,1)  v6 (0,1,1)  v7 (1,1,1)

For the structured tube the reference axes are (radial, circumferential, axial), so that
every cell has a positive Jacobian. The axis of the vessel is x; r = sqrt(y^2 + z^2),
theta = atan2(z, y).
"""

from __future__ import annotations

import dataclasses
import pathlib

import dolfinx.mesh
import meshio
import numpy as np
from mpi4py import MPI

from . import compat
from .errors import FEInputError

# Facet tag values.
LUMEN, OUTER, END_X0, END_X1, SYM_THETA0, SYM_THETA90 = 1, 2, 3, 4, 5, 6
FACET_NAMES = {LUMEN: "lumen", OUTER: "outer", END_X0: "end_x0", END_X1: "end_x1",
               SYM_THETA0: "symmetry_z0", SYM_THETA90: "symmetry_y0"}

# VTK / Abaqus C3D8 / Gmsh hexahedron order -> dolfinx tensor-product order.
VTK_TO_DOLFINX_HEX = np.array([0, 1, 3, 2, 4, 5, 7, 6])
DOLFINX_TO_VTK_HEX = np.argsort(VTK_TO_DOLFINX_HEX)

SECTORS = ("full", "quarter")


@dataclasses.dataclass
class TubeGeometry:
    """Reference geometry of a straight tube along x (mm)."""
    length: float
    inner_radius: float
    outer_radius: float
    x0: float = 0.0
    sector: str = "full"

    @property
    def x1(self):
        return self.x0 + self.length


@dataclasses.dataclass
class FEMesh:
    """A distributed dolfinx mesh with what the solver and the history need.

    ``nodes``/``cells`` (input order) are held on rank 0 only (None elsewhere).
    """
    mesh: object
    facet_tags: object
    geometry: TubeGeometry
    nodes: np.ndarray | None
    cells: np.ndarray | None
    num_nodes: int
    num_cells: int
    tol: float
    source: str


def _check_positive(name, value, integer=False):
    try:
        ok = np.isfinite(value) and value > 0
    except TypeError:
        ok = False
    if integer:
        ok = ok and float(value) == int(value)
    if not ok:
        kind = "a positive integer" if integer else "a positive number"
        raise FEInputError(f"{name} must be {kind}, got {value!r}")


def tube_arrays(length, inner_radius, outer_radius, n_radial, n_circumferential, n_axial,
                sector="full"):
    """Nodes (N,3) and hex cells (E,8, dolfinx order) of a structured tube.

    ``sector="full"``: n_circumferential cells around, periodic in theta without a seam
    (the last column of cells connects back to the first column of nodes).
    ``sector="quarter"``: 0 <= theta <= pi/2 with n_circumferential cells.
    Node index = (k * n_theta_nodes + j) * (n_radial + 1) + i (i radial, j theta, k axial);
    cell index = (k * n_circumferential + j) * n_radial + i.
    """
    _check_positive("geometry.length_mm", length)
    _check_positive("geometry.inner_radius_mm", inner_radius)
    _check_positive("geometry.outer_radius_mm", outer_radius)
    for name, n in (("mesh.n_radial", n_radial), ("mesh.n_circumferential", n_circumferential),
                    ("mesh.n_axial", n_axial)):
        _check_positive(name, n, integer=True)
    if not inner_radius < outer_radius:
        raise FEInputError(f"geometry.inner_radius_mm ({inner_radius}) must be smaller than "
                           f"geometry.outer_radius_mm ({outer_radius})")
    if sector not in SECTORS:
        raise FEInputError(f"geometry.sector must be one of {SECTORS}, got {sector!r}")
    nr, nt, nx = int(n_radial), int(n_circumferential), int(n_axial)
    if sector == "full" and nt < 4:
        raise FEInputError(f"mesh.n_circumferential must be at least 4 for a full tube, got {nt}")

    r = np.linspace(inner_radius, outer_radius, nr + 1)
    x = np.linspace(0.0, length, nx + 1)
    if sector == "full":
        ntn = nt
        theta = 2.0 * np.pi * np.arange(nt) / nt
        quarter_index = 4 * np.arange(nt)   # theta = q pi/2 exactly when 4 j / nt is integral
        q = quarter_index / nt
    else:
        ntn = nt + 1
        theta = 0.5 * np.pi * np.arange(nt + 1) / nt
        q = np.arange(nt + 1) / nt
    c, s = np.cos(theta), np.sin(theta)
    exact = np.isclose(q, np.round(q), rtol=0, atol=1e-12)
    qi = np.round(q).astype(int) % 4
    c[exact] = np.array([1.0, 0.0, -1.0, 0.0])[qi[exact]]
    s[exact] = np.array([0.0, 1.0, 0.0, -1.0])[qi[exact]]

    K, J, I = np.meshgrid(np.arange(nx + 1), np.arange(ntn), np.arange(nr + 1), indexing="ij")
    nodes = np.empty((nx + 1, ntn, nr + 1, 3))
    nodes[..., 0] = x[K]
    nodes[..., 1] = r[I] * c[J]
    nodes[..., 2] = r[I] * s[J]
    nodes = nodes.reshape(-1, 3)

    def nid(i, j, k):
        return (k * ntn + j) * (nr + 1) + i

    k, j, i = np.meshgrid(np.arange(nx), np.arange(nt), np.arange(nr), indexing="ij")
    k, j, i = k.ravel(), j.ravel(), i.ravel()
    jp = (j + 1) % ntn if sector == "full" else j + 1
    cells = np.stack([nid(i, j, k), nid(i + 1, j, k), nid(i, jp, k), nid(i + 1, jp, k),
                      nid(i, j, k + 1), nid(i + 1, j, k + 1), nid(i, jp, k + 1),
                      nid(i + 1, jp, k + 1)], axis=1).astype(np.int64)
    return nodes, cells


def _hex_jacobians_at_centre(nodes, cells):
    """det(dX/dxi) at the centre of each hex (dolfinx order)."""
    X = nodes[cells]                                   # (E, 8, 3)
    # derivatives of the trilinear shape functions at xi = (1/2, 1/2, 1/2)
    sign = np.array([[(v >> d) & 1 for d in range(3)] for v in range(8)], dtype=float)
    dN = (2.0 * sign - 1.0) / 4.0                      # (8, 3)
    Jm = np.einsum("eka,kb->eab", X, dN)
    return np.linalg.det(Jm)


def read_mesh_arrays(path):
    """Nodes (N,3) and linear hex cells (E,8, dolfinx order) from a meshio-readable file.

    Lower-dimensional cells (surface quads, lines, points, as Gmsh writes for physical
    groups) are ignored; any other volume cell type is an error. Nodes no hex uses are
    dropped, keeping the file's order of the rest.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FEInputError(f"mesh.file {str(path)!r} does not exist")
    try:
        m = meshio.read(str(path))
    except (Exception, SystemExit) as exc:  # meshio raises many types, even SystemExit
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FEInputError(f"mesh.file {str(path)!r} could not be read by meshio: {msg}") from None
    volume_types = {"tetra", "tetra10", "wedge", "wedge15", "pyramid", "pyramid13",
                    "hexahedron20", "hexahedron27", "hexahedron24", "wedge18", "pyramid14"}
    blocks = [b for b in m.cells if b.type == "hexahedron"]
    other = sorted({b.type for b in m.cells if b.type in volume_types})
    if other:
        raise FEInputError(f"mesh.file {str(path)!r} holds non-hexahedral volume cells "
                           f"({', '.join(other)}); only linear 8-node hexahedra are supported")
    if not blocks:
        found = ", ".join(sorted({b.type for b in m.cells})) or "no cells"
        raise FEInputError(f"mesh.file {str(path)!r} holds no linear hexahedra (found: {found})")
    cells_vtk = np.concatenate([np.asarray(b.data, dtype=np.int64) for b in blocks])
    points = np.asarray(m.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3) or points.shape[1] == 2:
        raise FEInputError(f"mesh.file {str(path)!r} is not a 3-D mesh")
    if not np.all(np.isfinite(points)):
        raise FEInputError(f"mesh.file {str(path)!r} has non-finite node coordinates")
    if cells_vtk.min() < 0 or cells_vtk.max() >= len(points):
        raise FEInputError(f"mesh.file {str(path)!r} has cells referring to missing nodes")
    used = np.unique(cells_vtk)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    nodes = points[used]
    cells = remap[cells_vtk][:, VTK_TO_DOLFINX_HEX]
    detj = _hex_jacobians_at_centre(nodes, cells)
    scale = np.ptp(nodes, axis=0).max() or 1.0
    bad = np.flatnonzero(np.abs(detj) <= 1e-12 * scale ** 3)
    if bad.size:
        raise FEInputError(f"mesh.file {str(path)!r} has {bad.size} degenerate hexahedra "
                           f"(first: cell {bad[0]}); check the node order")
    negative = np.flatnonzero(detj < 0)
    if 0 < negative.size < len(detj):
        # dolfinx integrates |det J|, but mixed orientation means a wrong node order
        minority = negative if negative.size <= len(detj) / 2 else np.flatnonzero(detj > 0)
        raise FEInputError(f"mesh.file {str(path)!r} mixes left- and right-handed hexahedra: "
                           f"cell {minority[0]} is inverted ({minority.size} such); check "
                           "the node order")
    return nodes, cells


def _tube_geometry_from_nodes(nodes):
    r = np.hypot(nodes[:, 1], nodes[:, 2])
    x = nodes[:, 0]
    theta = np.arctan2(nodes[:, 2], nodes[:, 1])
    ri, ro = float(r.min()), float(r.max())
    if not ri > 0:
        raise FEInputError("the mesh touches the x axis; expected a tube around the x axis")
    sector = "full"
    if theta.min() >= -1e-6 and theta.max() <= 0.5 * np.pi + 1e-6:
        sector = "quarter"
    return TubeGeometry(length=float(np.ptp(x)), inner_radius=ri, outer_radius=ro,
                        x0=float(x.min()), sector=sector)


def _facet_tags(mesh, geom, tol):
    """Tag the exterior facets: lumen, outer surface, both ends, the two cut planes."""
    tdim = mesh.topology.dim
    compat.exterior_facets(mesh)   # creates the facet-cell connectivity
    markers = [
        (LUMEN, lambda x: np.abs(np.hypot(x[1], x[2]) - geom.inner_radius) < tol),
        (OUTER, lambda x: np.abs(np.hypot(x[1], x[2]) - geom.outer_radius) < tol),
        (END_X0, lambda x: np.abs(x[0] - geom.x0) < tol),
        (END_X1, lambda x: np.abs(x[0] - geom.x1) < tol),
        (SYM_THETA0, lambda x: np.abs(x[2]) < tol),
        (SYM_THETA90, lambda x: np.abs(x[1]) < tol),
    ]
    found = {}
    for tag, marker in markers:
        for f in dolfinx.mesh.locate_entities_boundary(mesh, tdim - 1, marker):
            found.setdefault(int(f), tag)     # first match wins (lumen before ends, ...)
    facets = np.array(sorted(found), dtype=np.int32)
    values = np.array([found[f] for f in facets], dtype=np.int32)
    return dolfinx.mesh.meshtags(mesh, tdim - 1, facets, values)


def _distribute(comm, nodes, cells, geom, tol, source):
    if comm.rank == 0:
        mesh = compat.create_mesh(comm, cells, nodes)
    else:
        mesh = compat.create_mesh(comm, np.zeros((0, 8), np.int64), np.zeros((0, 3)))
    counts = comm.bcast((len(nodes), len(cells)) if comm.rank == 0 else None, root=0)
    tags = _facet_tags(mesh, geom, tol)
    return FEMesh(mesh=mesh, facet_tags=tags, geometry=geom,
                  nodes=nodes if comm.rank == 0 else None,
                  cells=cells if comm.rank == 0 else None,
                  num_nodes=counts[0], num_cells=counts[1], tol=tol, source=source)


def _default_comm(comm):
    return MPI.COMM_WORLD if comm is None else comm


def tube_mesh(length, inner_radius, outer_radius, n_radial, n_circumferential, n_axial,
              sector="full", comm=None):
    """Structured linear-hex tube along x, built on rank 0 and distributed (FEMesh)."""
    comm = _default_comm(comm)
    nodes = cells = None
    error = None
    if comm.rank == 0:
        try:
            nodes, cells = tube_arrays(length, inner_radius, outer_radius, n_radial,
                                       n_circumferential, n_axial, sector)
        except FEInputError as exc:
            error = exc
    error = comm.bcast(error, root=0)
    if error is not None:
        raise error
    geom = TubeGeometry(float(length), float(inner_radius), float(outer_radius), 0.0, sector)
    tol = 1e-8 * max(length, outer_radius)
    return _distribute(comm, nodes, cells, geom, tol,
                       f"tube {n_radial}x{n_circumferential}x{n_axial} ({sector})")


def read_mesh_file(path, comm=None):
    """Hex mesh from a meshio-readable file (Abaqus .inp, Gmsh .msh, ...), distributed.

    The tube's radii, length and sector are taken from the node coordinates (axis x).
    """
    comm = _default_comm(comm)
    nodes = cells = geom = None
    error = None
    if comm.rank == 0:
        try:
            nodes, cells = read_mesh_arrays(path)
            geom = _tube_geometry_from_nodes(nodes)
        except FEInputError as exc:
            error = exc
    error = comm.bcast(error, root=0)
    if error is not None:
        raise error
    geom = comm.bcast(geom, root=0)
    tol = 1e-6 * max(geom.length, geom.outer_radius)
    return _distribute(comm, nodes, cells, geom, tol, f"file {pathlib.Path(path).name}")
