"""W·U against dolfinx's own point evaluation of a P1 (Q1) displacement on a tube mesh built
with dolfinx (hexahedron coordinate element), nodes mapped back via input_global_indices."""
import numpy as np
import pytest

dolfinx = pytest.importorskip("dolfinx")
import dolfinx.fem  # noqa: E402
import dolfinx.geometry  # noqa: E402
import dolfinx.mesh  # noqa: E402
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402

from coupling import interpolation_operator  # noqa: E402
from coupling.meshes import tube_hex_mesh  # noqa: E402

RI, RO, L = 1.26, 2.32, 1.5
N_THETA = 16


def dolfinx_tube():
    nodes, cells = tube_hex_mesh(L, RI, RO, n_r=3, n_theta=N_THETA, n_x=5)
    try:
        element = ufl.VectorElement("Lagrange", ufl.hexahedron, 1)
    except AttributeError:  # newer ufl/basix
        import basix.ufl
        element = basix.ufl.element("Lagrange", "hexahedron", 1, shape=(3,))
    domain = ufl.Mesh(element)
    mesh = dolfinx.mesh.create_mesh(MPI.COMM_SELF, cells, nodes, domain)
    return nodes, cells, mesh


def function_space(mesh):
    try:
        return dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1))
    except AttributeError:
        return dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (3,)))


def colliding_cells(mesh, pts):
    """dolfinx's own point location: the cells that contain each point (dolfinx 0.5 builds
    ``BoundingBoxTree(mesh, dim)`` and ``compute_collisions``; 0.9 ``bb_tree`` and
    ``compute_collisions_points``)."""
    g = dolfinx.geometry
    if hasattr(g, "bb_tree"):
        cand = g.compute_collisions_points(g.bb_tree(mesh, mesh.topology.dim), pts)
    else:
        cand = g.compute_collisions(g.BoundingBoxTree(mesh, mesh.topology.dim), pts)
    return g.compute_colliding_cells(mesh, cand, pts)


def test_interpolation_matches_dolfinx_point_evaluation():
    nodes, cells, mesh = dolfinx_tube()
    V = function_space(mesh)
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: np.stack([0.1 * np.sin(2 * x[0]) * x[1], 0.05 * x[2] ** 2 - 0.02 * x[0] * x[1],
                                      0.03 * np.cos(x[1] * x[2]) + 0.01 * x[0]]))
    # nodal values in the input numbering: geometry node g ↔ input node input_global_indices[g];
    # P1 dofs are mapped cell by cell (dofs are not geometry nodes)
    igi = np.asarray(mesh.geometry.input_global_indices)
    gdm = mesh.geometry.dofmap
    vals = u.x.array.reshape(-1, 3)
    U = np.full((nodes.shape[0], 3), np.nan)
    n_cells = mesh.topology.index_map(3).size_local
    for c in range(n_cells):
        g = gdm.links(c) if hasattr(gdm, "links") else gdm[c]
        U[igi[g]] = vals[V.dofmap.cell_dofs(c)]
    assert not np.isnan(U).any()
    assert (igi != np.arange(igi.size)).any()  # dolfinx did renumber: the mapping is exercised
    # the geometry is the input geometry
    assert np.abs(mesh.geometry.x[:, :3] - nodes[igi]).max() < 1e-15

    rng = np.random.default_rng(0)
    M = 10_000
    sag = RI * (1 - np.cos(np.pi / N_THETA))  # faceted inner wall
    r = np.sqrt(rng.uniform((RI + sag + 1e-6) ** 2, RO ** 2 * np.cos(np.pi / N_THETA) ** 2, M))
    t = rng.uniform(0, 2 * np.pi, M)
    pts = np.stack([rng.uniform(0, L, M), r * np.cos(t), r * np.sin(t)], axis=1)

    colliding = colliding_cells(mesh, pts)
    first = np.array([colliding.links(i)[0] for i in range(M)], dtype=np.int32)
    ref = u.eval(pts, first)

    W = interpolation_operator(nodes, cells, pts)
    got = W @ U
    err = np.abs(got - ref).max()
    print(f"max |W·U − dolfinx eval| over {M} points: {err:.3e}")
    assert err < 1e-12
