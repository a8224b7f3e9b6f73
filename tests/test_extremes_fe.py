"""Extremes of the FE model, on a coarse 2 × 16 × 2 tube (MUMPS, < 1 s a
solve): pressure 0, 10× and 100× the physiological 13.332 kPa, bulk/shear ratio 10 … 10⁴,
mesh files with degenerate or inverted hexes.

Independent expectation: ``fe_models.tube_inflation_exact`` (semi-analytic incompressible
tube, plane strain for fixed ends). The coarse mesh carries a discretisation error
(κ/μ = 10⁴; measured on r_i: 0.019 mm at 13.332 kPa, 0.037 mm at 133 kPa, 0.049 mm at
1333 kPa, 6 cutbacks), so "the right answer" is checked as convergence towards the exact
radius under refinement (4 × 32 × 2: 0.013 and 0.025 mm), not as a fixed tolerance alone.
At κ/μ = 10³ and 1333 kPa the FE does NOT approach the incompressible solution (0.094 →
0.091 mm under refinement): p/κ = 3 %, the material is measurably compressible there, so the
high-pressure checks use κ/μ = 10⁴.
"""
import dataclasses

import meshio
import numpy as np
import pytest

pytest.importorskip("dolfinx")
fe_mesh = pytest.importorskip("fe_models.mesh")
fe_material = pytest.importorskip("fe_models.material")
fe_solver = pytest.importorskip("fe_models.solver")
fe_exact = pytest.importorskip("fe_models.exact")
from fe_models.errors import ConvergenceError, FEInputError  # noqa: E402
from multiscale.fe_settings import fe_settings  # noqa: E402
from multiscale.scene import load_scene  # noqa: E402

# a stiffening reduced polynomial (C10, C60) of the media's kind, MPa
C = [0.02, 0.0, 0.0, 0.0, 0.0, 20.0]
L, RI, RO = 4.5, 1.26, 2.32
P_PHYS = 0.013332  # MPa
COARSE, FINER = (2, 16, 2), (4, 32, 2)
_MESHES = {}
MUMPS = dataclasses.replace(fe_settings(load_scene()).solver, linear="mumps")


def femesh(shape):
    if shape not in _MESHES:
        _MESHES[shape] = fe_mesh.tube_mesh(L, RI, RO, *shape)
    return _MESHES[shape]


def solve(pressure, ratio=1e4, shape=COARSE, load_steps=2, max_cutbacks=6):
    mat = fe_material.make_material(C, bulk_shear_ratio=ratio)
    pt = fe_solver.PressurizedTube(femesh(shape), [mat], "fixed", MUMPS)
    pt.pressurize(pressure, load_steps, max_cutbacks)
    return pt


def radii(pt):
    """Mean deformed radius of the lumen and outer nodes (mm), displacement (N,3)."""
    X = pt.V.tabulate_dof_coordinates()
    u = pt.u.x.array.reshape(-1, 3)[: X.shape[0]]
    r0 = np.hypot(X[:, 1], X[:, 2])
    x = X + u
    r = np.hypot(x[:, 1], x[:, 2])
    return r[np.isclose(r0, RI)].mean(), r[np.isclose(r0, RO)].mean(), u


def exact(pressure):
    return fe_exact.tube_inflation_exact(C, RI, RO, pressure, "fixed")


def test_zero_pressure_nothing_moves():
    pt = solve(0.0)
    _, _, u = radii(pt)
    assert np.abs(u).max() < 1e-12
    sigma, _ = pt.cell_fields()
    assert np.abs(sigma.x.array).max() < 1e-9 * P_PHYS


def test_exact_solution_at_zero_pressure_is_the_reference():
    ri, ro, lz = exact(0.0)
    assert (ri, ro, lz) == pytest.approx((RI, RO, 1.0), abs=1e-12)


def test_tiny_pressure_is_linear_and_finite():
    """The closest the solver lets us get to 0: 1e-9 × physiological pressure gives a
    displacement 1e-9 × the linearised one (finite, no spurious motion)."""
    pt = solve(1e-9 * P_PHYS)
    ri, ro, u = radii(pt)
    assert np.all(np.isfinite(u))
    assert np.abs(u[:, 0]).max() < 1e-14  # fixed ends, axisymmetric: no axial motion
    e = exact(1e-9 * P_PHYS)
    # relative error of the radial displacement as at small strain: a few % on this mesh
    assert ri - RI == pytest.approx(e[0] - RI, rel=0.15)
    assert 0 < ri - RI < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("factor", [10, 100])
def test_high_pressure_converges_by_cutback_to_the_exact_radii_or_names_the_pressure_reached(factor):
    p = factor * P_PHYS
    try:
        coarse = solve(p)
    except ConvergenceError as exc:
        msg = str(exc)
        assert f"{p * 1e3:.4g} kPa" in msg and "reached" in msg
        assert exc.pressure_mpa is not None and 0 <= exc.pressure_mpa < p
        return
    assert coarse.cutbacks >= 1  # the nominal 2 steps are too large: cutback was needed
    ri_c, ro_c, u = radii(coarse)
    assert np.all(np.isfinite(u))
    e = exact(p)
    err_c = abs(ri_c - e[0])
    assert err_c < 0.15 * (e[0] - RI)  # bounded by the coarse mesh's discretisation error
    finer = solve(p, shape=FINER)
    ri_f, ro_f, _ = radii(finer)
    # the right answer: the error shrinks under refinement (measured ×0.37 at 13.332 kPa)
    assert abs(ri_f - e[0]) < 0.7 * err_c
    assert abs(ro_f - e[1]) < 0.7 * abs(ro_c - e[1])


def test_100x_pressure_with_tight_compressibility_stops_naming_the_pressure():
    """κ/μ = 10⁵ at 1333 kPa: Newton diverges even after 6 cutbacks — a ConvergenceError
    naming the pressure reached, never a wrong answer."""
    p = 100 * P_PHYS
    try:
        pt = solve(p, ratio=1e5)
    except ConvergenceError as exc:
        assert "kPa" in str(exc) and f"of {p * 1e3:.4g} kPa" in str(exc)
        assert exc.load_factor is not None and 0 <= exc.load_factor < 1
        return
    ri, _, _ = radii(pt)
    e = exact(p)
    assert abs(ri - e[0]) < 0.15 * (e[0] - RI)


def test_bulk_shear_ratio_10_to_1e4_no_locking():
    e = exact(P_PHYS)
    err = {}
    ri_of = {}
    for ratio in (10, 100, 1e3, 1e4):
        ri, _, u = radii(solve(P_PHYS, ratio=ratio))
        assert np.all(np.isfinite(u))
        ri_of[ratio] = ri
        err[ratio] = ri - e[0]
    # no locking: the near-incompressible error does not grow with κ/μ (a locking element's
    # displacement would shrink towards 0 as κ/μ → ∞)
    assert abs(err[1e4]) <= 1.05 * abs(err[100])
    assert abs(err[1e3]) <= 1.05 * abs(err[100])
    assert abs(err[1e4]) < 0.1 * (e[0] - RI)
    # ratio 10: compressible, so softer than the incompressible tube: larger lumen, bounded
    assert ri_of[10] > ri_of[1e4]
    assert abs(err[10]) < 0.2 * (e[0] - RI)


# ---------------------------------------------------------------- mesh files

def write_inp(path, nodes, cells_dolfinx):
    cells = np.asarray(cells_dolfinx)[:, fe_mesh.DOLFINX_TO_VTK_HEX]
    meshio.write(str(path), meshio.Mesh(nodes, [("hexahedron", cells)]), file_format="abaqus")


def tube_arrays():
    nodes, cells = fe_mesh.tube_arrays(L, RI, RO, 2, 16, 2)
    return nodes, cells.copy()


def test_mesh_file_round_trip_is_accepted(tmp_path):
    nodes, cells = tube_arrays()
    write_inp(tmp_path / "ok.inp", nodes, cells)
    n2, c2 = fe_mesh.read_mesh_arrays(tmp_path / "ok.inp")
    assert c2.shape == cells.shape and np.allclose(np.sort(n2, axis=0), np.sort(nodes, axis=0))


def test_mesh_file_with_degenerate_hex_names_the_cell(tmp_path):
    nodes, cells = tube_arrays()
    # flatten cell 9: its four ξ2 = 1 vertices onto its ξ2 = 0 face (distinct nodes, zero volume)
    nodes = np.vstack([nodes, nodes[cells[9, :4]]])
    cells[9, 4:] = np.arange(len(nodes) - 4, len(nodes))
    write_inp(tmp_path / "flat.inp", nodes, cells)
    with pytest.raises(FEInputError, match=r"degenerate hexahedra \(first: cell 9\)"):
        fe_mesh.read_mesh_file(tmp_path / "flat.inp")


def test_mesh_file_with_inverted_hex_is_an_error_naming_the_cell(tmp_path):
    nodes, cells = tube_arrays()
    cells[13] = cells[13][[1, 0, 3, 2, 5, 4, 7, 6]]
    write_inp(tmp_path / "inv.inp", nodes, cells)
    with pytest.raises(FEInputError, match=r"left- and right-handed.*cell 13\b.*inverted"):
        fe_mesh.read_mesh_file(tmp_path / "inv.inp")
