"""The solver's Jacobian is one UFL form with three measures (isochoric part on 2x2x2 Gauss
points, volumetric part on one point, follower pressure on the lumen). Check that dolfinx /
FFCx assemble it, and a one-point form subtracted from it, exactly as the sum of the
separately assembled parts (mixed quadrature degrees in one form are assembled right)."""

import numpy as np
import pytest

pytest.importorskip("dolfinx")
import ufl  # noqa: E402
from fe_models import compat, mesh as fe_mesh, material as fe_material  # noqa: E402
from fe_models import solver as fe_solver  # noqa: E402
from fe_models.mesh import LUMEN  # noqa: E402
from multiscale.fe_settings import fe_settings  # noqa: E402
from multiscale.scene import load_scene  # noqa: E402


def dense(form):
    A = compat.assemble_matrix(compat.form(form, fe_solver.JIT_OPTIONS), [])
    A.assemble()
    return A.convert("dense").getDenseArray().copy()


@pytest.fixture(scope="module")
def deformed_tube():
    """A coarse tube at a random deformed state (displacements ~ 0.02 mm) under 13.3 kPa."""
    femesh = fe_mesh.tube_mesh(1.0, 1.26, 2.32, 2, 8, 2)
    mat = fe_material.make_material([0.0357, 0.01], bulk_shear_ratio=1000.0)
    pt = fe_solver.PressurizedTube(femesh, [mat], "fixed", fe_settings(load_scene()).solver)
    rng = np.random.default_rng(3)
    pt.u.x.array[:] = 0.02 * rng.standard_normal(pt.u.x.array.shape)
    pt.pressure.value = 0.013332
    return pt, femesh


@pytest.mark.slow
def test_jacobian_equals_the_sum_of_its_parts(deformed_tube):
    pt, femesh = deformed_tube
    mesh, u = femesh.mesh, pt.u
    v, du = ufl.TestFunction(u.function_space), ufl.TrialFunction(u.function_space)
    F, J = fe_solver.kinematics(u)
    nmax = pt.coef.function_space.num_sub_spaces or 1
    c = ufl.as_vector([pt.coef[i] for i in range(nmax)])
    dx2 = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 2})
    dx1 = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 1})
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=femesh.facet_tags,
                     metadata={"quadrature_degree": 2})

    def hessian(energy):
        return ufl.derivative(ufl.derivative(energy, u, v), u, du)

    traction = pt.pressure * J * ufl.inv(F).T * ufl.FacetNormal(mesh)
    parts = (dense(hessian(fe_solver.isochoric_energy(F, J, c) * dx2))
             + dense(hessian(fe_solver.volumetric_energy(J, pt.d1) * dx1))
             + dense(ufl.derivative(ufl.inner(traction, v) * ds(LUMEN), u, du)))
    pt._jacobian()
    full = pt.A.convert("dense").getDenseArray()
    scale = np.abs(parts).max()
    assert scale > 0
    # the solver's matrix has the Dirichlet rows/columns replaced: compare the free dofs
    free = np.setdiff1d(np.arange(full.shape[0]), np.concatenate([b.dof_indices()[0] for b in pt.bcs]))
    assert np.abs(full[np.ix_(free, free)] - parts[np.ix_(free, free)]).max() < 1e-12 * scale

    # a one-point form with a cell-wise coefficient subtracted inside one form
    dJ_du = J * ufl.inner(ufl.inv(F).T, ufl.grad(du))
    dJ_v = J * ufl.inner(ufl.inv(F).T, ufl.grad(v))
    m = pt.d1 * (dJ_du * dJ_v + (J - 1.0) * ufl.derivative(dJ_v, u, du)) * dx1
    jac = ufl.derivative(ufl.derivative(fe_solver.isochoric_energy(F, J, c) * dx2
                                        + fe_solver.volumetric_energy(J, pt.d1) * dx1, u, v), u, du)
    jac = jac + ufl.derivative(ufl.inner(traction, v) * ds(LUMEN), u, du)
    assert np.abs(dense(jac - m) - (parts - dense(m))).max() < 1e-12 * scale
