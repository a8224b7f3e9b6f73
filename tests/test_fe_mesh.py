"""Tube meshes and mesh files (fe_models.mesh)."""

import numpy as np
import pytest

pytest.importorskip("dolfinx")
meshio = pytest.importorskip("meshio")

from fe_models import FEInputError  # noqa: E402
from fe_models import mesh as M  # noqa: E402


def test_full_tube_is_periodic_without_seam():
    nodes, cells = M.tube_arrays(4.5, 1.26, 2.32, 3, 12, 4)
    assert nodes.shape == (3 * 0 + 4 * 12 * 5, 3) and cells.shape == (3 * 12 * 4, 8)
    # no duplicated nodes (a seam would duplicate the theta = 0 column)
    assert len(np.unique(np.round(nodes, 12), axis=0)) == len(nodes)
    # every node is used, every cell has 8 distinct nodes
    assert np.array_equal(np.unique(cells), np.arange(len(nodes)))
    assert all(len(set(c)) == 8 for c in cells)
    # radii and length
    r = np.hypot(nodes[:, 1], nodes[:, 2])
    assert r.min() == pytest.approx(1.26) and r.max() == pytest.approx(2.32)
    assert nodes[:, 0].min() == 0 and nodes[:, 0].max() == pytest.approx(4.5)
    # nodes exactly on the planes y = 0 and z = 0 (for the symmetry conditions)
    assert np.count_nonzero(nodes[:, 1] == 0) == 2 * 4 * 5
    assert np.count_nonzero(nodes[:, 2] == 0) == 2 * 4 * 5


def test_cells_in_dolfinx_tensor_product_order_and_positive():
    nodes, cells = M.tube_arrays(4.5, 1.26, 2.32, 2, 8, 3)
    X = nodes[cells]
    r = np.hypot(X[..., 1], X[..., 2])
    th = np.unwrap(np.arctan2(X[..., 2], X[..., 1]), axis=1)
    # v1 - v0 radial, v2 - v0 circumferential, v4 - v0 axial
    assert np.all(r[:, 1] > r[:, 0]) and np.allclose(th[:, 1], th[:, 0])
    assert np.all(th[:, 2] > th[:, 0]) and np.allclose(r[:, 2], r[:, 0])
    assert np.all(X[:, 4, 0] > X[:, 0, 0])
    for a, b in ((3, 1), (3, 2), (7, 5), (6, 4)):
        assert np.all(np.abs(X[:, a] - X[:, b]).sum(axis=1) > 0)
    assert np.all(M._hex_jacobians_at_centre(nodes, cells) > 0)


def test_quarter_sector():
    nodes, cells = M.tube_arrays(4.5, 1.26, 2.32, 2, 4, 3, sector="quarter")
    assert nodes.shape[0] == 3 * 5 * 4 and cells.shape[0] == 2 * 4 * 3
    th = np.arctan2(nodes[:, 2], nodes[:, 1])
    assert th.min() == 0.0 and th.max() == pytest.approx(np.pi / 2)
    assert np.count_nonzero(nodes[:, 1] == 0) == 3 * 4


@pytest.mark.parametrize("kwargs, what", [
    (dict(inner_radius=2.5), "smaller"), (dict(inner_radius=2.32), "smaller"),
    (dict(length=0.0), "length"), (dict(n_radial=0), "n_radial"),
    (dict(n_axial=2.5), "n_axial"), (dict(n_circumferential=-4), "n_circumferential"),
    (dict(sector="half"), "sector")])
def test_bad_tube_arguments(kwargs, what):
    args = dict(length=4.5, inner_radius=1.26, outer_radius=2.32, n_radial=2,
                n_circumferential=8, n_axial=2)
    args.update(kwargs)
    with pytest.raises(FEInputError, match=what):
        M.tube_arrays(**args)


def test_distributed_tube_facet_tags():
    fm = M.tube_mesh(4.5, 1.26, 2.32, 2, 16, 4)
    counts = np.bincount(fm.facet_tags.values, minlength=7)
    comm = fm.mesh.comm
    counts = comm.allreduce(counts)
    assert counts[M.LUMEN] == 16 * 4 and counts[M.OUTER] == 16 * 4
    assert counts[M.END_X0] == 2 * 16 and counts[M.END_X1] == 2 * 16
    assert counts[M.SYM_THETA0] == 0 and counts[M.SYM_THETA90] == 0
    assert fm.num_nodes == 3 * 16 * 5 and fm.num_cells == 2 * 16 * 4
    fq = M.tube_mesh(4.5, 1.26, 2.32, 2, 4, 4, sector="quarter")
    cq = comm.allreduce(np.bincount(fq.facet_tags.values, minlength=7))
    assert cq[M.SYM_THETA0] == 2 * 4 and cq[M.SYM_THETA90] == 2 * 4


@pytest.mark.parametrize("fmt, suffix", [("abaqus", ".inp"), ("gmsh22", ".msh"),
                                         ("gmsh", ".msh")])
def test_mesh_file_round_trip(tmp_path, fmt, suffix):
    nodes, cells = M.tube_arrays(4.5, 1.26, 2.32, 2, 8, 3)
    path = tmp_path / f"tube{suffix}"
    # files hold VTK/Abaqus/Gmsh hexahedron order; add a boundary quad block and an
    # unused node, which the reader must ignore
    extra = np.vstack([nodes, [[9.0, 9.0, 9.0]]])
    quads = cells[:4][:, [0, 1, 3, 2]]
    blocks = [("hexahedron", cells[:, M.DOLFINX_TO_VTK_HEX])]
    if fmt != "gmsh":          # meshio's Gmsh 4.1 writer wants entity tags for two blocks
        blocks.append(("quad", quads))
    meshio.Mesh(extra, blocks).write(path, file_format=fmt)
    n2, c2 = M.read_mesh_arrays(path)
    np.testing.assert_allclose(n2, nodes, atol=1e-12)
    assert np.array_equal(c2, cells)
    fm = M.read_mesh_file(path)
    assert fm.geometry.inner_radius == pytest.approx(1.26)
    assert fm.geometry.outer_radius == pytest.approx(2.32)
    assert fm.geometry.length == pytest.approx(4.5) and fm.geometry.sector == "full"


def test_bad_mesh_files(tmp_path):
    with pytest.raises(FEInputError, match="does not exist"):
        M.read_mesh_file(tmp_path / "none.msh")
    garbage = tmp_path / "garbage.msh"
    garbage.write_text("this is not a mesh\n")
    with pytest.raises(FEInputError, match="could not be read"):
        M.read_mesh_file(garbage)
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    tet = tmp_path / "tet.msh"
    meshio.Mesh(pts, [("tetra", np.array([[0, 1, 2, 3]]))]).write(tet, file_format="gmsh22")
    with pytest.raises(FEInputError, match="non-hexahedral"):
        M.read_mesh_file(tet)
    flat = tmp_path / "flat.inp"
    nodes, cells = M.tube_arrays(4.5, 1.26, 2.32, 1, 4, 1)
    bad = cells[:, M.DOLFINX_TO_VTK_HEX].copy()
    bad[0, 4:] = bad[0, :4]                       # collapse the first hexahedron
    meshio.Mesh(nodes, [("hexahedron", bad)]).write(flat, file_format="abaqus")
    with pytest.raises(FEInputError, match="degenerate"):
        M.read_mesh_file(flat)
