"""Point location in hexahedra: interior points on distorted and annular (curved) cells,
faces/edges/nodes with the lowest-index tie-break, points just outside, Numba vs NumPy
reference, bad meshes."""
import numpy as np
import pytest

from coupling import CellLocator, CouplingError, locate, require_inside
from coupling.locate_reference import locate_reference
from coupling.meshes import box_hex_mesh
from coupling.trilinear import map_to_physical


def forward(nodes, cells, cell, xi):
    return map_to_physical(nodes[cells[cell]], xi)


@pytest.mark.parametrize("mesh", ["distorted", "tube"])
def test_interior_points_recover_cell_and_xi(mesh, distorted_box, small_tube):
    nodes, cells = distorted_box() if mesh == "distorted" else small_tube()
    rng = np.random.default_rng(1)
    cell = rng.integers(0, cells.shape[0], 3000)
    xi = rng.uniform(1e-3, 1 - 1e-3, (3000, 3))
    p = forward(nodes, cells, cell, xi)
    c, x = locate(nodes, cells, p)
    assert np.array_equal(c, cell)
    assert np.abs(x - xi).max() < 1e-12


def _lowest_cell_with_nodes(cells, node_set):
    has = np.isin(cells, list(node_set)).sum(axis=1) == len(node_set)
    return int(np.flatnonzero(has)[0])


@pytest.mark.parametrize("mesh", ["distorted", "tube"])
def test_faces_edges_nodes_go_to_lowest_index_cell(mesh, distorted_box, small_tube):
    nodes, cells = distorted_box(seed=2) if mesh == "distorted" else small_tube()
    rng = np.random.default_rng(3)
    loc = CellLocator(nodes, cells)
    checked = 0
    for e in rng.choice(cells.shape[0], 25, replace=False):
        for kind in ("node", "edge", "face"):
            xi = rng.uniform(0.05, 0.95, 3)
            fixed = {"node": 3, "edge": 2, "face": 1}[kind]
            axes = rng.choice(3, fixed, replace=False)
            corner = rng.integers(0, 2, 3)
            xi[axes] = corner[axes]
            # the vertices of the entity: local k whose bits match on the fixed axes
            ks = [k for k in range(8) if all(((k >> a) & 1) == corner[a] for a in axes)]
            entity = {int(cells[e, k]) for k in ks}
            expected = _lowest_cell_with_nodes(cells, entity)
            p = forward(nodes, cells, np.array([e]), xi[None])
            c, x = loc.locate(p)
            assert c[0] == expected, (kind, e)
            assert np.abs(forward(nodes, cells, c, x) - p).max() < 1e-12
            checked += 1
    assert checked == 75


def test_every_node_is_found_in_its_lowest_cell(distorted_box):
    nodes, cells = distorted_box(seed=4)
    c, x = locate(nodes, cells, nodes)
    expected = np.array([np.flatnonzero((cells == n).any(axis=1))[0] for n in range(nodes.shape[0])])
    assert np.array_equal(c, expected)
    assert np.abs(forward(nodes, cells, c, x) - nodes).max() < 1e-12


def test_points_just_outside_get_minus_one():
    nodes, cells = box_hex_mesh((0, 0, 0), (1.0, 2.0, 3.0), (2, 3, 4))
    rng = np.random.default_rng(5)
    inside = rng.uniform((0, 0, 0), (1, 2, 3), (200, 3))
    out = inside.copy()
    out[:100, 0] = 1.0 + 1e-6  # just beyond the face x = 1
    out[100:, 2] = -1e-6       # just below z = 0
    far = np.array([[10.0, 10, 10], [-5, 1, 1], [0.5, 1.0, 1e9]])
    c, x = locate(nodes, cells, np.vstack([out, far]))
    assert (c == -1).all() and np.isnan(x).all()
    # exactly on the boundary face: inside
    on = inside.copy()
    on[:, 0] = 1.0
    c, _ = locate(nodes, cells, on)
    assert (c >= 0).all()


def test_tube_points_outside_faceted_wall_and_in_lumen(small_tube):
    nodes, cells = small_tube()
    rng = np.random.default_rng(6)
    t = rng.uniform(0, 2 * np.pi, 500)
    x = rng.uniform(0, 2.0, 500)
    lumen = np.stack([x, 1.0 * np.cos(t), 1.0 * np.sin(t)], axis=1)
    beyond = np.stack([x, 2.33 * np.cos(t), 2.33 * np.sin(t)], axis=1)
    c, _ = locate(nodes, cells, np.vstack([lumen, beyond]))
    assert (c == -1).all()
    # the inner wall is faceted: a point at r = Ri mid-facet lies in the lumen, outside every cell
    mid = np.pi / 12
    r_facet = 1.26 * np.cos(mid)  # distance of the facet midpoint from the axis
    pts = np.array([[1.0, 1.26 * np.cos(mid), 1.26 * np.sin(mid)],
                    [1.0, (r_facet - 1e-7) * np.cos(mid), (r_facet - 1e-7) * np.sin(mid)],
                    [1.0, (r_facet + 1e-7) * np.cos(mid), (r_facet + 1e-7) * np.sin(mid)]])
    c, _ = locate(nodes, cells, pts)
    assert c[0] >= 0 and c[1] == -1 and c[2] >= 0


def test_numba_kernel_matches_numpy_reference(distorted_box):
    nodes, cells = distorted_box(seed=7, shape=(3, 3, 3))
    rng = np.random.default_rng(8)
    lo, hi = nodes.min(axis=0) - 0.3, nodes.max(axis=0) + 0.3
    random_pts = rng.uniform(lo, hi, (1500, 3))  # inside, outside, near the wavy boundary
    cell = rng.integers(0, cells.shape[0], 300)
    xi = rng.uniform(0, 1, (300, 3))
    xi[:100, 0] = 0.0
    xi[100:200, 1:] = 1.0
    on_entities = forward(nodes, cells, cell, xi)
    pts = np.vstack([random_pts, on_entities, nodes])
    c1, x1 = locate(nodes, cells, pts)
    c2, x2 = locate_reference(nodes, cells, pts)
    assert np.array_equal(c1, c2)
    assert 0 < (c1 >= 0).sum() < pts.shape[0]
    ok = c1 >= 0
    assert np.abs(x1[ok] - x2[ok]).max() < 1e-12


def test_periodic_seam_of_full_tube(small_tube):
    nodes, cells = small_tube()
    rng = np.random.default_rng(9)
    t = rng.uniform(-1e-3, 1e-3, 400)  # around θ = 0
    r = rng.uniform(1.3, 2.3, 400)
    pts = np.stack([rng.uniform(0, 2, 400), r * np.cos(t), r * np.sin(t)], axis=1)
    c, x = locate(nodes, cells, pts)
    assert (c >= 0).all()
    assert np.abs(forward(nodes, cells, c, x) - pts).max() < 1e-12


def test_degenerate_inverted_and_tangled_cells_are_named():
    nodes, cells = box_hex_mesh((0, 0, 0), (2, 2, 2), (2, 2, 2))
    mirrored = cells.copy()
    mirrored[5] = mirrored[5][[k ^ 1 for k in range(8)]]  # swap ξ0 → inverted orientation
    with pytest.raises(CouplingError, match="cell 5 is inverted"):
        locate(nodes, mirrored, nodes)
    locate(nodes, mirrored, nodes, orientation="any")  # accepted when orientation is not required
    flat = nodes.copy()
    flat[cells[7, 7]] = flat[cells[7, 6]] + [1e-14, 0, 0]  # collapse an edge of cell 7 (its box corner)
    with pytest.raises(CouplingError, match="cell 7 is degenerate"):
        locate(flat, cells, nodes)
    tangled = nodes.copy()
    tangled[cells[0, 7]] = nodes[cells[0, 0]] - 0.3  # vertex (1,1,1) pulled past vertex (0,0,0)
    with pytest.raises(CouplingError, match="cell 0 is degenerate or tangled"):
        locate(tangled, cells, nodes)
    whole_mirror = cells[:, [k ^ 1 for k in range(8)]]
    with pytest.raises(CouplingError, match="cell 0 is inverted"):
        locate(nodes, whole_mirror, nodes, orientation="positive")


def test_bad_shapes_and_indices():
    nodes, cells = box_hex_mesh((0, 0, 0), (1, 1, 1), (2, 2, 2))
    pts = np.full((3, 3), 0.5)
    with pytest.raises(CouplingError, match=r"nodes must have shape \(N,3\)"):
        locate(nodes[:, :2], cells, pts)
    with pytest.raises(CouplingError, match=r"cells must have shape \(E,8\)"):
        locate(nodes, cells[:, :4], pts)
    bad = cells.copy()
    bad[2, 3] = nodes.shape[0]
    with pytest.raises(CouplingError, match="cell 2 refers to node indices"):
        locate(nodes, bad, pts)
    bad[2, 3] = -1
    with pytest.raises(CouplingError, match="cell 2 refers"):
        locate(nodes, bad, pts)
    rep = cells.copy()
    rep[1, 0] = rep[1, 1]
    with pytest.raises(CouplingError, match="cell 1 repeats a node"):
        locate(nodes, rep, pts)
    with pytest.raises(CouplingError, match="integer node indices"):
        locate(nodes, cells + 0.5, pts)
    with pytest.raises(CouplingError, match=r"points must have shape \(M,3\)"):
        locate(nodes, cells, pts[:, :2])
    nanpts = pts.copy()
    nanpts[1, 1] = np.nan
    with pytest.raises(CouplingError, match=r"points\[1\]"):
        locate(nodes, cells, nanpts)
    assert issubclass(CouplingError, ValueError)


def test_require_inside_messages():
    nodes, cells = box_hex_mesh((0, 0, 0), (1, 1, 1), (2, 2, 2))
    loc = CellLocator(nodes, cells)
    pts = np.array([[0.5, 0.5, 0.5], [3.0, 0.5, 0.5]])
    c, _ = loc.locate(pts)
    with pytest.raises(CouplingError, match=r"1 of 2 agents lie outside every FE cell \(#1 at \(3, 0.5, 0.5\)"):
        require_inside(c, pts, "agents", loc)
    far = pts + 10
    c, _ = loc.locate(far)
    with pytest.raises(CouplingError, match="the FE mesh and the agents do not overlap"):
        require_inside(c, far, "agents", loc)
    require_inside(np.array([0, 1]), pts)  # all inside: no error


def test_snap_projects_points_just_outside_onto_nearest_cell(small_tube):
    nodes, cells = small_tube()
    loc = CellLocator(nodes, cells)
    rng = np.random.default_rng(10)
    xi = rng.uniform(0.05, 0.95, (200, 3))
    xi[:, 1] = 1.0  # on the outer wall facets (ξ1 ∥ r) of the outermost radial layer
    # cells are ordered (x, r, θ) with 3 radial layers of 12 cells: outer layer has r index 2
    layer = (np.arange(cells.shape[0]) // 12) % 3
    cell = rng.choice(np.flatnonzero(layer == 2), 200)
    on = forward(nodes, cells, cell, xi)
    r = np.hypot(on[:, 1], on[:, 2])
    gap = np.where(np.arange(200) < 100, 2e-4, 5e-3)
    p = on.copy()
    p[:, 1:] *= ((r + gap) / r)[:, None]  # pushed radially outward
    c, x = loc.locate(p)
    assert (c == -1).all()
    c2, x2, d = loc.snap(p, c, x, snap_tolerance=1e-3)
    assert (c2[:100] >= 0).all() and (c2[100:] == -1).all()
    assert np.all(d[:100] <= 2e-4 + 1e-12) and np.all(d[:100] > 1e-4)
    assert np.all(d[100:] > 1e-3)
    # the projected point is on the cell, at distance d from the original point
    back = forward(nodes, cells, c2[:100], x2[:100])
    assert np.allclose(np.linalg.norm(back - p[:100], axis=1), d[:100], atol=1e-12)
    assert np.abs(x2[:100, 1] - 1.0).max() < 1e-9


def _thin_band_points(nodes, cells, n, rng):
    """Points inside a cell within 1e-13..1e-9 (log-uniform, in ξ) of one of its faces that
    is shared with another cell. → (cell (n,), ξ (n,3), points (n,3) mm)."""
    face_nodes = {}
    for e in range(cells.shape[0]):
        for axis in range(3):
            for side in (0, 1):
                ks = [k for k in range(8) if ((k >> axis) & 1) == side]
                face_nodes.setdefault(frozenset(cells[e, ks].tolist()), []).append((e, axis, side))
    interior = [owners for owners in face_nodes.values() if len(owners) == 2]
    picks = rng.integers(0, len(interior), n)
    cell = np.empty(n, dtype=np.int64)
    xi = rng.uniform(0.05, 0.95, (n, 3))
    depth = 10.0 ** rng.uniform(-13, -9, n)
    depth[: n // 4] = rng.uniform(0, 1e-12, n // 4)  # the band within 1e-12 of the face
    for i, f in enumerate(picks):
        e, axis, side = interior[f][rng.integers(0, 2)]
        cell[i] = e
        xi[i, axis] = depth[i] if side == 0 else 1.0 - depth[i]
    return cell, xi, forward(nodes, cells, cell, xi)


@pytest.mark.parametrize("implementation", [locate, locate_reference])
def test_points_just_inside_an_interior_face_keep_their_cell(implementation, distorted_box):
    """A point inside cell A within 1e-13..1e-9 (in ξ) of a face shared with a lower-index
    cell B is not given to B with ξ clipped: the trilinear interpolation of a nodal field at
    the located (cell, ξ) equals the exact value in A to 1e-12."""
    nodes, cells = distorted_box(seed=11)
    rng = np.random.default_rng(12)
    cell, xi, points = _thin_band_points(nodes, cells, 2000, rng)
    field = rng.uniform(-1.0, 1.0, (nodes.shape[0], 3))  # nodal values, O(1)
    exact = map_to_physical(field[cells[cell]], xi)
    c, x = implementation(nodes, cells, points)
    assert (c >= 0).all()
    assert np.abs(map_to_physical(field[cells[c]], x) - exact).max() <= 1e-12
    assert np.abs(forward(nodes, cells, c, x) - points).max() <= 1e-12
    # beyond the round-off reach (1e-13 in the neighbour's ξ) every point keeps its cell
    deep = np.abs(xi - np.clip(xi, 1e-12, 1 - 1e-12)).max(axis=1) == 0
    assert deep.sum() > 1000 and np.array_equal(c[deep], cell[deep])
