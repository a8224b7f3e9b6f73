"""linear = "al_gamg" (augmented-Lagrangian preconditioner): same answer as lagged_lu."""

import numpy as np
import pytest

pytest.importorskip("dolfinx")
fe_mesh = pytest.importorskip("fe_models.mesh")
fe_material = pytest.importorskip("fe_models.material")
fe_solver = pytest.importorskip("fe_models.solver")
from fe_models.errors import ConvergenceError, FEInputError  # noqa: E402

C10 = 0.0357
L, RI, RO = 4.5, 1.26, 2.32
P = 0.013332   # MPa
_MESHES = {}


def femesh(shape=(2, 16, 4)):
    if shape not in _MESHES:
        _MESHES[shape] = fe_mesh.tube_mesh(L, RI, RO, *shape)
    return _MESHES[shape]


def solve(linear, ratio=1000.0, ends="fixed", shape=(2, 16, 4), coeffs=(C10,), steps=3,
          max_cutbacks=4, **options):
    mat = fe_material.make_material(list(coeffs), bulk_shear_ratio=ratio)
    pt = fe_solver.PressurizedTube(femesh(shape), [mat], ends=ends,
                                   options=fe_solver.SolverOptions(linear=linear, **options))
    pt.pressurize(P, steps, max_cutbacks)
    return pt


@pytest.mark.parametrize("ends", ["fixed", "free"])
@pytest.mark.parametrize("ratio", [10.0, 1000.0, 1e4])
def test_same_displacement_as_lagged_lu(ends, ratio):
    ref = solve("lagged_lu", ratio, ends)
    al = solve("al_gamg", ratio, ends)
    assert al.linear == "al_gamg"
    u_ref, u_al = ref.u.x.array, al.u.x.array
    scale = np.abs(u_ref).max()
    assert scale > 1e-3
    # both Newton iterations stop at |R| <= 1e-9 |f_ext|: displacements agree to ~1e-8
    assert np.abs(u_al - u_ref).max() <= 1e-7 * scale
    t = al.timing_summary()
    assert t["inner_krylov_iterations"] > 0 and t["preconditioner_setups"] >= 1


def test_stiffening_material_and_two_step_ramp():
    six = (0.01, 0.05, 0.3, 1.0, 3.0, 6.0)
    ref = solve("lagged_lu", coeffs=six, shape=(2, 16, 5))
    al = solve("al_gamg", coeffs=six, shape=(2, 16, 5))
    scale = np.abs(ref.u.x.array).max()
    assert np.abs(al.u.x.array - ref.u.x.array).max() <= 1e-7 * scale


@pytest.mark.parametrize("gamma,theta", [(1.0, 1.0), (30.0, 4.0)])
def test_other_parameters_same_answer(gamma, theta):
    ref = solve("lagged_lu")
    al = solve("al_gamg", al_gamma=gamma, al_theta=theta)
    scale = np.abs(ref.u.x.array).max()
    assert np.abs(al.u.x.array - ref.u.x.array).max() <= 1e-7 * scale


def test_failing_linear_solve_is_not_returned_silently():
    # one inner iteration and one outer iteration per linear solve: GMRES fails every
    # time; Newton then cannot converge and the step is cut back until it gives up
    with pytest.raises(ConvergenceError, match="Newton failed"):
        solve("al_gamg", al_inner_max_it=1, krylov_max_it=1, max_newton_iterations=4,
              max_cutbacks=1)


@pytest.mark.parametrize("over", [
    {"linear": "al_gmg"}, {"linear": "al_gamg", "al_gamma": 0.0},
    {"linear": "al_gamg", "al_gamma": -3.0}, {"linear": "al_gamg", "al_theta": float("nan")},
    {"linear": "al_gamg", "al_theta": "2"}, {"linear": "al_gamg", "al_inner_max_it": 0},
    {"linear": "al_gamg", "al_inner_max_it": 2.5}])
def test_bad_option_is_input_error(over):
    with pytest.raises(FEInputError):
        fe_solver.SolverOptions(**over).validate()
