"""Extremes of the coupling: agents exactly on hex faces, edges and nodes and just outside
the mesh; NaN in positions and nodes (NaN in FE history files: test_coupling_fe_history.py); degenerate,
tangled and inverted hexes; a zero-pressure (all-zero) FE history that must move nothing.

Independent expectations: the owner of a point on a shared entity is computed here from the
connectivity (lowest index of the cells holding all the entity's nodes); the displacement at
a point is an affine field evaluated directly at the point.
"""
import numpy as np
import pytest

from coupling import (CouplingError, FEHistory, build_interpolation, interpolation_operator, locate,
                      read_fe_history, write_fe_history)
from coupling.meshes import box_hex_mesh, tube_hex_mesh

AFFINE_A = np.array([[0.3, -0.2, 0.1], [0.05, 0.4, -0.3], [-0.1, 0.2, 0.25]])
AFFINE_B = np.array([0.01, -0.02, 0.03])


def affine(x):
    return x @ AFFINE_A.T + AFFINE_B


def coarse_tube():
    # the coarse FE resolution of the suite: 2 (r) × 16 (θ) × 4 (x) hexes
    return tube_hex_mesh(4.5, 1.26, 2.32, n_r=2, n_theta=16, n_x=4)


def entity_points(cells, nodes):
    """Every node, edge midpoint and face centre of the mesh, with the owner expected by the
    documented tie rule (lowest index of the cells containing all the entity's nodes) and the
    ξ expected in that owner. Entities are keyed by their sorted node set, so a shared face
    or edge appears once."""
    # local vertex k = i + 2j + 4l at ξ = (i, j, l)
    vxi = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], float)
    entities = {}
    local_sets = []
    for a in range(3):  # edges: pairs differing in one axis
        for k in range(8):
            if not (k >> a) & 1:
                local_sets.append((k, k | (1 << a)))
    for a in range(3):  # faces: ξ_a = 0 or 1
        for side in (0, 1):
            local_sets.append(tuple(k for k in range(8) if ((k >> a) & 1) == side))
    for e, cell in enumerate(cells):
        for k in range(8):
            entities.setdefault((int(cell[k]),), e)
        for ls in local_sets:
            key = tuple(sorted(int(cell[k]) for k in ls))
            entities.setdefault(key, e)  # cells visited in ascending index: first = lowest
    pts, owner, xi = [], [], []
    for key, e in entities.items():
        pts.append(nodes[list(key)].mean(axis=0))
        owner.append(e)
        loc = [list(cells[e]).index(n) for n in key]
        xi.append(vxi[loc].mean(axis=0))
    return np.array(pts), np.array(owner), np.array(xi)


@pytest.mark.parametrize("mesh", ["box", "tube"])
def test_points_on_nodes_edges_faces_have_deterministic_owner_boundary_xi_and_exact_interpolation(mesh):
    if mesh == "box":
        nodes, cells = box_hex_mesh([0, 0, 0], [1.0, 0.5, 0.25], (3, 2, 2))
    else:
        nodes, cells = coarse_tube()
    pts, owner, xi_expected = entity_points(cells, nodes)
    assert len(pts) > 100
    cell, xi = locate(nodes, cells, pts)
    assert np.array_equal(cell, owner)  # lowest-index cell holding the entity
    assert np.abs(xi - xi_expected).max() < 1e-9  # on the boundary of the reference cube
    on_boundary = (np.isclose(xi, 0, atol=1e-9) | np.isclose(xi, 1, atol=1e-9)).any(axis=1)
    assert on_boundary.all()
    assert xi.min() >= 0.0 and xi.max() <= 1.0
    # deterministic: the same answer on a second call and in another point order
    cell2, xi2 = locate(nodes, cells, pts[::-1])
    assert np.array_equal(cell2[::-1], cell) and np.array_equal(xi2[::-1], xi)
    # interpolation of an affine nodal field is exact there
    W = interpolation_operator(nodes, cells, pts)
    assert np.abs(W @ affine(nodes) - affine(pts)).max() < 1e-12


def test_points_just_outside_get_minus_one_raise_and_snap_onto_the_face():
    nodes, cells = box_hex_mesh([0, 0, 0], [1.0, 0.5, 0.25], (3, 2, 2))
    rng = np.random.default_rng(4)
    on_face = np.column_stack([rng.uniform(0, 1, 20), rng.uniform(0, 0.5, 20), np.full(20, 0.25)])
    for eps in (1e-9, 1e-6, 1e-3):  # mm beyond the top face z = 0.25 (cell height 0.125)
        outside = on_face + [0, 0, eps]
        cell, xi = locate(nodes, cells, outside)
        assert (cell == -1).all() and np.isnan(xi).all()
        with pytest.raises(CouplingError, match="do not overlap"):
            interpolation_operator(nodes, cells, outside)
        mixed = np.vstack([[[0.5, 0.25, 0.1]], outside])
        with pytest.raises(CouplingError, match=r"20 of 21 points lie outside every FE cell"):
            interpolation_operator(nodes, cells, mixed)
        # explicit policy: projected onto the face, exact interpolation at the projection
        it = build_interpolation(nodes, cells, mixed, snap_tolerance=2 * eps)
        assert (it.cell >= 0).all()
        assert np.allclose(it.snap_distance[1:], eps, rtol=1e-6, atol=0)
        assert np.all(it.xi[1:, 2] == 1.0)
        projected = np.vstack([mixed[:1], on_face])
        assert np.abs(it.apply(affine(nodes)) - affine(projected)).max() < 1e-12
        # a tolerance below the distance leaves them outside: clear error
        with pytest.raises(CouplingError, match="outside every FE cell"):
            build_interpolation(nodes, cells, mixed, snap_tolerance=0.5 * eps)
    # exactly on the boundary face is inside (ξ_2 = 1), no snapping needed
    cell, xi = locate(nodes, cells, on_face)
    assert (cell >= 0).all() and np.all(xi[:, 2] == 1.0)


def test_tube_points_just_outside_the_faceted_walls_and_ends():
    nodes, cells = coarse_tube()
    rng = np.random.default_rng(5)
    # just beyond the end planes x = 0 and x = 4.5, inside the annulus
    r = rng.uniform(1.4, 2.1, 10)
    t = rng.uniform(0, 2 * np.pi, 10)
    ends = np.column_stack([np.where(np.arange(10) % 2, 4.5 + 1e-9, -1e-9), r * np.cos(t), r * np.sin(t)])
    cell, _ = locate(nodes, cells, ends)
    assert (cell == -1).all()
    # mid-way between nodes: the true outer circle r = Ro lies beyond the outer facet (the
    # chord at Ro cos(π/16)); just inside the lumen facet (chord at Ri cos(π/16)) is outside
    tm = (np.arange(16) + 0.5) * 2 * np.pi / 16
    c = np.cos(np.pi / 16)
    for radius, expect_inside in ((2.32, False), (1.26 * c * (1 - 1e-9), False), (1.26 * c * (1 + 1e-9), True),
                                  (2.32 * c * (1 - 1e-9), True), (2.32 * c * (1 + 1e-9), False)):
        p = np.column_stack([np.full(16, 1.0), radius * np.cos(tm), radius * np.sin(tm)])
        cell, _ = locate(nodes, cells, p)
        assert np.all((cell >= 0) == expect_inside), radius


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_in_points_or_nodes_is_a_clear_error(bad):
    nodes, cells = coarse_tube()
    pts = np.array([[1.0, 1.5, 0.1], [1.0, 1.6, 0.2], [2.0, 1.5, 0.3]])
    pts[1, 2] = bad
    with pytest.raises(CouplingError, match=r"points\[1\]"):
        locate(nodes, cells, pts)
    with pytest.raises(CouplingError, match=r"points\[1\]|must be finite"):
        interpolation_operator(nodes, cells, pts)
    nodes = nodes.copy()
    nodes[7, 0] = bad
    with pytest.raises(CouplingError, match="node 7"):
        locate(nodes, cells, pts[[0]])


def _one_cell_family():
    nodes, cells = box_hex_mesh([0, 0, 0], [1.0, 1.0, 1.0], (2, 2, 2))
    return nodes.copy(), cells.copy()


def test_degenerate_hex_is_named():
    nodes, cells = _one_cell_family()
    # collapse cell 5 to zero volume at one vertex: move its vertex 7 onto vertex 6 (a distinct
    # node index at the same coordinates)
    n7, n6 = cells[5, 7], cells[5, 6]
    nodes[n7] = nodes[n6]
    with pytest.raises(CouplingError, match=r"cell \d+ is degenerate or tangled"):
        locate(nodes, cells, [[0.25, 0.25, 0.25]])
    # which cell: the lowest index among those using node n7 (the check names the first)
    first = int(np.flatnonzero((cells == n7).any(axis=1))[0])
    with pytest.raises(CouplingError, match=rf"cell {first} is degenerate"):
        interpolation_operator(nodes, cells, [[0.25, 0.25, 0.25]])


def test_flat_hex_and_repeated_node_are_named():
    nodes, cells = _one_cell_family()
    flat = nodes.copy()
    flat[:, 2] = np.where(flat[:, 2] > 0.75, 0.5, flat[:, 2])  # top layer squashed onto z = 0.5
    with pytest.raises(CouplingError, match=r"cell 1 is degenerate or tangled"):
        locate(flat, cells, [[0.25, 0.25, 0.25]])
    rep = cells.copy()
    rep[3, 7] = rep[3, 6]
    with pytest.raises(CouplingError, match=r"cell 3 repeats a node"):
        locate(nodes, rep, [[0.25, 0.25, 0.25]])


def test_tangled_hex_is_named():
    nodes, cells = _one_cell_family()
    # push the outer corner node of cell 7 through the cell (past its centre): the Jacobian
    # changes sign inside the cell
    corner = int(np.flatnonzero(np.all(nodes == 1.0, axis=1))[0])
    nodes[corner] = [0.55, 0.55, 0.55]
    with pytest.raises(CouplingError, match=r"cell 7 is degenerate or tangled"):
        locate(nodes, cells, [[0.25, 0.25, 0.25]])


def test_inverted_hex_is_named_in_box_and_tube():
    nodes, cells = _one_cell_family()
    inv = cells.copy()
    inv[6] = inv[6][[1, 0, 3, 2, 5, 4, 7, 6]]  # mirrored in ξ0
    with pytest.raises(CouplingError, match=r"cell 6 is inverted"):
        locate(nodes, inv, [[0.25, 0.25, 0.25]])
    with pytest.raises(CouplingError, match=r"cell 6 is inverted"):
        locate(nodes, inv, [[0.25, 0.25, 0.25]], orientation="positive")
    # the policy that accepts mirrored cells still interpolates exactly inside the mirrored cell
    p = nodes[inv[6]].mean(axis=0, keepdims=True)
    W = interpolation_operator(nodes, inv, p, orientation="any")
    assert np.abs(W @ affine(nodes) - affine(p)).max() < 1e-12
    tn, tc = coarse_tube()
    tc = tc.copy()
    tc[37] = tc[37][[4, 5, 6, 7, 0, 1, 2, 3]]  # mirrored in ξ2 (θ)
    with pytest.raises(CouplingError, match=r"cell 37 is inverted"):
        interpolation_operator(tn, tc, [[1.0, 1.5, 0.1]])


def _history(nodes, cells, S=3, displacement=None):
    E, N = cells.shape[0], nodes.shape[0]
    load = np.linspace(0, 1, S)
    disp = np.zeros((S, N, 3)) if displacement is None else displacement
    return FEHistory(nodes=nodes, cells=cells, load=load, pressure_mpa=0.0 * load, displacement=disp,
                     inner_radius_mm=np.full(S, 1.26), outer_radius_mm=np.full(S, 2.32),
                     stress=np.zeros((E, 3, 3)), stress_cylindrical=np.zeros((E, 3)),
                     centre_deformed=nodes[cells].mean(axis=1), attrs={"ends": "fixed"})


def test_inverted_hex_in_fe_history_is_named_when_coupling(tmp_path):
    nodes, cells = coarse_tube()
    cells = cells.copy()
    cells[21] = cells[21][[2, 3, 0, 1, 6, 7, 4, 5]]  # mirrored in ξ1 (r)
    path = tmp_path / "fe_history.h5"
    write_fe_history(path, _history(nodes, cells))
    h = read_fe_history(path)  # the file itself is consistent; geometry is checked on use
    with pytest.raises(CouplingError, match=r"cell 21 is inverted"):
        build_interpolation(h.nodes, h.cells, [[1.0, 1.5, 0.1]])


@pytest.mark.slow
def test_zero_pressure_history_moves_nothing():
    """Pressure 0 for the agents: an all-zero FE history drives an equilibrated tissue
    nowhere (lumen fixed at its reference, the rest re-equilibrated in place)."""
    ab = pytest.importorskip("ab_models")
    from coupling import drive_tissue

    nodes, cells = coarse_tube()
    r = 0.06
    rng = np.random.default_rng(0)
    # a few hundred agents in a 90° sector slab of the wall, well inside the mesh
    pts = ab.seed_poisson_disc(
        lambda p: (np.hypot(p[:, 1], p[:, 2]) > 1.3) & (np.hypot(p[:, 1], p[:, 2]) < 2.28)
        & (p[:, 1] > 0.02) & (p[:, 2] > 0.02) & (p[:, 0] > 0.05) & (p[:, 0] < 1.0),
        [0, 0, 0], [1.05, 2.32, 2.32], 2.1 * r, seed=int(rng.integers(100)))
    assert 150 < len(pts) < 1500
    tissue = ab.make_tissue(pts, r, cutoff=1.2)
    field = ab.ForceField(np.array([0.05, 0, 0, 0, 0, 180.0]))
    eq = ab.equilibrate(tissue, field, tol=1e-7, max_iterations=20000)
    assert eq.converged
    tissue.reference = tissue.positions.copy()  # the equilibrated state is the reference
    before = tissue.positions.copy()
    hist = _history(nodes, cells)
    W = build_interpolation(nodes, cells, tissue.reference)
    rep = drive_tissue(tissue, field, hist, W, ends="fixed", tol=1e-7,
                       near_lumen=lambda p, d: np.hypot(p[:, 1], p[:, 2]) < 1.26 + d,
                       progress=False)
    assert np.all(np.isfinite(tissue.positions))
    assert rep.converged
    # honest tolerance: the equilibrium is only known to the force tolerance (1e-7 of the
    # characteristic force), and follow_trajectory always relaxes its relax_iterations, so the
    # agents creep by that residual: measured 1.4e-7 mm = 2.4e-6 R. Bound: 1e-5 R.
    moved = np.linalg.norm(tissue.positions - before, axis=1).max()
    assert rep.max_deviation_mm < 1e-5 * r and moved < 1e-5 * r
    # and the lumen agents are exactly where they were
    lumen = np.hypot(before[:, 1], before[:, 2]) < 1.26 + 2 * r
    assert lumen.any() and np.array_equal(tissue.positions[lumen], before[lumen])
