"""linear = "gmg" (geometric multigrid on the structured tube): same answer as lagged_lu,
bounded iteration counts, bad input."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("dolfinx")
meshio = pytest.importorskip("meshio")
fe_mesh = pytest.importorskip("fe_models.mesh")
fe_material = pytest.importorskip("fe_models.material")
fe_solver = pytest.importorskip("fe_models.solver")
from petsc4py import PETSc  # noqa: E402

from fe_models import history  # noqa: E402
from fe_models.errors import ConvergenceError, FEInputError  # noqa: E402
from multiscale.fe_settings import fe_settings  # noqa: E402
from multiscale.scene import load_scene  # noqa: E402

C10 = 0.0357
L, RI, RO = 4.5, 1.26, 2.32
P = 0.013332   # MPa
_MESHES = {}
SOLVER = fe_settings(load_scene()).solver       # the default scene's


def solver(linear, **tuning):
    return dataclasses.replace(SOLVER, linear=linear, **tuning)


def femesh(shape, sector="full"):
    key = (shape, sector)
    if key not in _MESHES:
        _MESHES[key] = fe_mesh.tube_mesh(L, RI, RO, *shape, sector=sector)
    return _MESHES[key]


def tube(linear, shape, ends="fixed", sector="full", ratio=1000.0, **options):
    mat = fe_material.make_material([C10], bulk_shear_ratio=ratio)
    return fe_solver.PressurizedTube(femesh(shape, sector), [mat], ends,
                                     solver(linear, **options))


def inner_radius(pt):
    fm = pt.femesh
    x = pt.V.tabulate_dof_coordinates()
    return history.surface_radii(x, pt.u.x.array.reshape(-1, 3), fm.geometry.inner_radius,
                                 fm.geometry.outer_radius, fm.tol)[0]


@pytest.mark.slow
@pytest.mark.parametrize("ends,sector,shape", [("fixed", "full", (2, 16, 6)),
                                               ("free", "full", (2, 16, 6)),
                                               ("free", "quarter", (2, 6, 5))])
def test_same_inner_radius_as_lagged_lu(ends, sector, shape):
    ref = tube("lagged_lu", shape, ends, sector)
    ref.pressurize(P, 3, 4)
    # a small coarse level so that the coarse tube has three levels
    gmg = tube("gmg", shape, ends, sector, gmg_coarse_dofs=200)
    assert gmg.linear == "gmg" and len(gmg._gmg.level_dofs) >= 2
    gmg.pressurize(P, 3, 4)
    assert abs(inner_radius(gmg) - inner_radius(ref)) <= 1e-9
    scale = np.abs(ref.u.x.array).max()
    assert np.abs(gmg.u.x.array - ref.u.x.array).max() <= 1e-7 * scale
    t = gmg.timing_summary()
    assert t["krylov_iterations"] > 0 and t["preconditioner_setups"] >= 1


@pytest.mark.slow
@pytest.mark.parametrize("smoother", ["chebyshev", "multiplicative"])
def test_iterations_bounded_on_two_meshes(smoother):
    """GMRES iterations to rtol 1e-6 for the pressurised Jacobian (kappa/mu = 1000) from a
    fixed random right-hand side stay bounded from 1,008 to 6,240 dofs."""
    its = []
    for shape in ((2, 16, 6), (4, 32, 12)):
        pt = tube("gmg", shape, gmg_smoother=smoother, gmg_coarse_dofs=300)
        pt.pressurize(0.2 * P, 1, 2)
        pt._jacobian()
        ksp = pt.ksp
        ksp.setTolerances(rtol=1e-6, max_it=200)
        ksp.getPC().setReusePreconditioner(False)
        b = pt.b.duplicate()
        a = np.random.default_rng(0).standard_normal(b.getLocalSize())
        for bc in pt.bcs:
            a[bc.dof_indices()[0]] = 0.0
        b.array[:] = a
        x = b.duplicate()
        ksp.solve(b, x)
        assert ksp.getConvergedReason() > 0
        r = b.duplicate()
        pt.A.mult(x, r)
        r.axpy(-1.0, b)
        assert r.norm() <= 1.01e-6 * b.norm()
        its.append(ksp.getIterationNumber())
    # white-noise right-hand side; measured 52, 53 (chebyshev) and 39, 48 (multiplicative)
    assert max(its) <= 60 and its[1] <= 1.3 * its[0] + 2, its


def test_failing_linear_solve_ends_in_convergence_error():
    # one GMRES iteration per linear solve: Newton cannot converge, the step is cut back
    # until it gives up
    pt = tube("gmg", (2, 16, 6), gmg_coarse_dofs=200, krylov_max_it=1,
              max_newton_iterations=4)
    with pytest.raises(ConvergenceError, match="Newton failed"):
        pt.pressurize(P, 1, 1)


def test_mesh_from_file_is_input_error(tmp_path):
    nodes, cells = fe_mesh.tube_arrays(L, RI, RO, 2, 8, 3)
    path = tmp_path / "tube.msh"
    meshio.Mesh(nodes, [("hexahedron", cells[:, fe_mesh.DOLFINX_TO_VTK_HEX])]).write(
        path, file_format="gmsh22")
    fm = fe_mesh.read_mesh_file(path)
    mat = fe_material.make_material([C10], bulk_shear_ratio=1000.0)
    with pytest.raises(FEInputError, match="structured tube"):
        fe_solver.PressurizedTube(fm, [mat], "fixed", solver("gmg"))
    # the other solvers take the same mesh
    fe_solver.PressurizedTube(fm, [mat], "fixed", solver("lagged_lu"))


def test_nodes_not_on_the_grid_are_input_error():
    from fe_models.multigrid import TubeMultigrid
    pt = tube("lagged_lu", (2, 16, 6))
    x = pt.V.tabulate_dof_coordinates().copy()
    cons = np.zeros(x.size, dtype=bool)
    geom = pt.femesh.geometry
    TubeMultigrid(x, cons, (2, 16, 6), geom, pt.femesh.tol)      # fine as it is
    with pytest.raises(FEInputError, match="not the vertices"):
        TubeMultigrid(x, cons, (3, 16, 6), geom, pt.femesh.tol)
    x[5, 0] += 0.1
    with pytest.raises(FEInputError, match="not the vertices"):
        TubeMultigrid(x, cons, (2, 16, 6), geom, pt.femesh.tol)


@pytest.mark.parametrize("over, what", [
    ({"linear": "gmg_x"}, "solver.linear"), ({"gmg_smoother": "jacobi"}, "gmg_smoother"),
    ({"gmg_coarse_dofs": 0}, "gmg_coarse_dofs"), ({"gmg_coarse_dofs": 2.5}, "gmg_coarse_dofs"),
    ({"gmg_coarse_dofs": True}, "gmg_coarse_dofs")])
def test_bad_option_is_input_error(over, what):
    with pytest.raises(FEInputError, match=what):
        tube(**{"linear": "gmg", "shape": (2, 8, 3), **over})


def test_petsc_options_do_not_leak():
    # the multigrid options live under the solver's own prefix
    tube("gmg", (2, 16, 6))
    assert not PETSc.Options().hasName("pc_mg_galerkin")


def test_auto_picks_gmg_beyond_the_direct_limit_on_a_tube_only(tmp_path, monkeypatch):
    mat = fe_material.make_material([C10], bulk_shear_ratio=1000.0)
    auto = solver("auto")
    assert fe_solver.PressurizedTube(femesh((2, 8, 3)), [mat], "fixed", auto).linear == "lagged_lu"
    monkeypatch.setattr(fe_solver, "AUTO_GMG_DOFS", 10)
    monkeypatch.setattr(fe_solver, "AUTO_DIRECT_DOFS", 10)
    assert fe_solver.PressurizedTube(femesh((2, 8, 3)), [mat], "fixed", auto).linear == "gmg"
    nodes, cells = fe_mesh.tube_arrays(L, RI, RO, 2, 8, 3)
    path = tmp_path / "tube.msh"
    meshio.Mesh(nodes, [("hexahedron", cells[:, fe_mesh.DOLFINX_TO_VTK_HEX])]).write(
        path, file_format="gmsh22")
    fm = fe_mesh.read_mesh_file(path)
    assert fe_solver.PressurizedTube(fm, [mat], "fixed", auto).linear == "gamg"
