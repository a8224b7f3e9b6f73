"""Trilinear interpolation operator W: exactness (affine fields on any hex, trilinear-in-ξ
fields against the paper's sevenfold linear interpolation, eq. 3), structure, the fast
Numba paths equal to scipy's product, outside policies."""
import numpy as np
import pytest
import scipy.sparse as sp

from coupling import CouplingError, apply_operator, build_interpolation, interpolation_operator
from coupling.meshes import box_hex_mesh
from coupling.trilinear import map_to_physical


def random_points_in_cells(nodes, cells, n, rng, lo=0.0, hi=1.0):
    cell = rng.integers(0, cells.shape[0], n)
    xi = rng.uniform(lo, hi, (n, 3))
    return cell, xi, map_to_physical(nodes[cells[cell]], xi)


def lerp(c0, c1, t):
    """Paper eq. 3 in reference coordinates: c = c0 + t (c1 − c0)."""
    return c0 + t[:, None] * (c1 - c0)


def sevenfold(U8, xi):
    """The paper's sevenfold linear interpolation (Fig. 2): c00, c01, c10, c11, c0, c1, c.
    U8 (M,8,C) corner values in dolfinx order (k = i + 2j + 4l), xi (M,3)."""
    a, b, c = xi[:, 0], xi[:, 1], xi[:, 2]
    c00 = lerp(U8[:, 0], U8[:, 1], a)  # j=0, l=0
    c10 = lerp(U8[:, 2], U8[:, 3], a)  # j=1, l=0
    c01 = lerp(U8[:, 4], U8[:, 5], a)  # j=0, l=1
    c11 = lerp(U8[:, 6], U8[:, 7], a)  # j=1, l=1
    c0 = lerp(c00, c10, b)
    c1 = lerp(c01, c11, b)
    return lerp(c0, c1, c)


@pytest.mark.parametrize("mesh", ["distorted", "tube"])
def test_affine_field_is_exact_on_any_hex(mesh, distorted_box, small_tube):
    nodes, cells = distorted_box(seed=11) if mesh == "distorted" else small_tube()
    rng = np.random.default_rng(12)
    A = rng.normal(size=(3, 3))
    b = rng.normal(size=3)
    _, _, p = random_points_in_cells(nodes, cells, 5000, rng)
    W = interpolation_operator(nodes, cells, p)
    u = W @ (nodes @ A.T + b)
    assert np.abs(u - (p @ A.T + b)).max() < 1e-12


@pytest.mark.parametrize("mesh", ["distorted", "tube"])
def test_random_trilinear_field_in_xi_matches_sevenfold_interpolation(mesh, distorted_box, small_tube):
    nodes, cells = distorted_box(seed=13) if mesh == "distorted" else small_tube()
    rng = np.random.default_rng(14)
    U = rng.normal(size=(nodes.shape[0], 3))
    cell, xi, p = random_points_in_cells(nodes, cells, 5000, rng)
    W = interpolation_operator(nodes, cells, p)
    exact = sevenfold(U[cells[cell]], xi)
    assert np.abs(W @ U - exact).max() < 1e-12


def test_trilinear_polynomial_in_x_on_nonuniform_cuboids():
    """On axis-aligned cuboids (the paper's case) a field trilinear in (x, y, z) is exact."""
    nodes, cells = box_hex_mesh((0, 0, 0), (1, 1, 1), (3, 4, 5))
    rng = np.random.default_rng(15)
    # non-uniform spacing per axis, still cuboids
    for d in range(3):
        g = np.unique(nodes[:, d])
        gn = np.sort(np.concatenate([[0, 1], rng.uniform(0, 1, g.size - 2)]))
        nodes[:, d] = gn[np.searchsorted(g, nodes[:, d])] * (d + 2)
    coef = rng.normal(size=(8, 3))

    def f(x):
        X, Y, Z = x[:, 0], x[:, 1], x[:, 2]
        basis = np.stack([np.ones_like(X), X, Y, Z, X * Y, Y * Z, X * Z, X * Y * Z], axis=1)
        return basis @ coef

    p = rng.uniform(0, 1, (4000, 3)) * [2, 3, 4]
    W = interpolation_operator(nodes, cells, p)
    assert np.abs(W @ f(nodes) - f(p)).max() < 1e-12


def test_operator_structure(small_tube):
    nodes, cells = small_tube()
    rng = np.random.default_rng(16)
    cell, xi, p = random_points_in_cells(nodes, cells, 1000, rng)
    W = interpolation_operator(nodes, cells, p)
    assert sp.isspmatrix_csr(W) and W.shape == (1000, nodes.shape[0])
    assert np.array_equal(np.diff(W.indptr), np.full(1000, 8))
    assert np.allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-14)
    assert W.data.min() >= 0.0
    assert np.array_equal(np.sort(W.indices.reshape(-1, 8), axis=1), np.sort(cells[cell], axis=1))
    # nodes map onto themselves: W(nodes) is a selection
    Wn = interpolation_operator(nodes, cells, nodes)
    assert np.abs(Wn @ nodes - nodes).max() < 1e-12
    assert np.abs(Wn.toarray() - np.eye(nodes.shape[0])).max() < 1e-12


def test_fast_paths_equal_scipy_product(distorted_box):
    nodes, cells = distorted_box(seed=17)
    rng = np.random.default_rng(18)
    _, _, p = random_points_in_cells(nodes, cells, 20000, rng)
    interp = build_interpolation(nodes, cells, p)
    U = rng.normal(size=(nodes.shape[0], 3))
    ref = interp.matrix @ U
    scale = np.abs(ref).max()
    assert np.abs(interp.apply(U) - ref).max() <= 1e-15 * scale
    out = np.empty((p.shape[0], 3))
    assert interp.apply(U, out=out) is out
    assert np.abs(out - ref).max() <= 1e-15 * scale
    assert np.abs(apply_operator(interp.matrix, U) - ref).max() <= 1e-15 * scale
    v = U[:, 0].copy()
    assert np.abs(interp.apply(v) - interp.matrix @ v).max() <= 1e-15 * scale
    U5 = rng.normal(size=(nodes.shape[0], 5))
    assert np.array_equal(interp.apply(U5), interp.matrix @ U5)  # other column counts: scipy's product
    assert np.abs(apply_operator(interp.matrix, U5) - interp.matrix @ U5).max() <= 1e-14 * scale
    with pytest.raises(CouplingError, match="FE nodes"):
        interp.apply(U[:-1])


def test_outside_points_raise_unless_snapped():
    nodes, cells = box_hex_mesh((0, 0, 0), (1, 1, 1), (2, 2, 2))
    rng = np.random.default_rng(19)
    p = rng.uniform(0, 1, (50, 3))
    p[7] = [1.0005, 0.3, 0.4]  # 0.5 µm beyond the face x = 1
    with pytest.raises(CouplingError, match=r"1 of 50 points lie outside every FE cell \(#7"):
        interpolation_operator(nodes, cells, p)
    interp = build_interpolation(nodes, cells, p, snap_tolerance=1e-3)
    assert interp.cell[7] >= 0 and abs(interp.snap_distance[7] - 5e-4) < 1e-12
    A = rng.normal(size=(3, 3))
    u = interp.matrix @ (nodes @ A.T)
    assert np.abs(u[7] - np.array([1.0, 0.3, 0.4]) @ A.T).max() < 1e-12  # projected onto the face
    with pytest.raises(CouplingError, match="1 of 50"):
        build_interpolation(nodes, cells, p, outside="snap", snap_tolerance=1e-4)
    with pytest.raises(CouplingError, match="needs snap_tolerance"):
        build_interpolation(nodes, cells, p, outside="snap")
    with pytest.raises(CouplingError, match="outside must be one of"):
        build_interpolation(nodes, cells, p, outside="ignore")


def test_removed_snap_distance_keyword_names_snap_tolerance():
    nodes, cells = box_hex_mesh((0, 0, 0), (1, 1, 1), (2, 2, 2))
    p = np.array([[0.5, 0.5, 0.5], [1.0005, 0.3, 0.4]])
    with pytest.raises(TypeError, match="snap_tolerance="):
        build_interpolation(nodes, cells, p, snap_distance=1e-3)
    with pytest.raises(TypeError, match="unexpected keyword argument 'snap_tol'"):
        build_interpolation(nodes, cells, p, snap_tol=1e-3)
    with pytest.raises(TypeError, match="snap_tolerance="):
        interpolation_operator(nodes, cells, p, snap_distance=1e-3)


def test_mesh_and_agents_that_do_not_overlap(small_tube):
    nodes, cells = small_tube()
    agents = np.random.default_rng(20).uniform(10, 11, (300, 3))
    with pytest.raises(CouplingError, match="the FE mesh and the agents do not overlap"):
        build_interpolation(nodes, cells, agents, what="agents")
    with pytest.raises(CouplingError, match="do not overlap"):
        build_interpolation(nodes, cells, agents, what="agents", snap_tolerance=0.01)
    # agents given in metres instead of mm: far inside the lumen, still no overlap
    mm_agents = np.array([[1.0, 1.5, 0.0], [1.5, 0.0, -2.0]]) * 1e-3
    with pytest.raises(CouplingError, match="do not overlap"):
        interpolation_operator(nodes, cells, mm_agents)
