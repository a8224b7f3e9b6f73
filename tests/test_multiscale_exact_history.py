"""The exact-tube FE history: radii, incompressibility and stress of the analytic solution."""
import numpy as np
import pytest

pytest.importorskip("fe_models.exact")
from multiscale.exact_history import exact_tube_history  # noqa: E402


@pytest.mark.parametrize("ends", ["fixed", "free"])
def test_exact_history_keeps_volume_and_hits_radii(ends):
    h = exact_tube_history([0.0354], 4.5, 1.26, 2.32, 0.013332, ends, n_radial=2,
                           n_circumferential=16, n_axial=4, load_steps=2)
    x = h.nodes + h.displacement[-1]
    r = np.hypot(x[:, 1], x[:, 2])
    r0 = np.hypot(h.nodes[:, 1], h.nodes[:, 2])
    assert r[np.isclose(r0, 1.26)] == pytest.approx(h.inner_radius_mm[-1], rel=1e-12)
    assert r[np.isclose(r0, 2.32)] == pytest.approx(h.outer_radius_mm[-1], rel=1e-12)
    length = x[:, 0].max() - x[:, 0].min()
    v0 = np.pi * (2.32**2 - 1.26**2) * 4.5
    v = np.pi * (h.outer_radius_mm[-1]**2 - h.inner_radius_mm[-1]**2) * length
    assert v == pytest.approx(v0, rel=1e-10)
    if ends == "fixed":
        assert length == pytest.approx(4.5, rel=1e-14)
    # tension around, compression through the wall
    assert np.all(h.stress_cylindrical[:, 0] > 0) and np.all(h.stress_cylindrical[:, 1] <= 0)
    np.testing.assert_allclose(np.trace(h.stress, axis1=1, axis2=2), h.stress_cylindrical.sum(axis=1),
                               atol=1e-14)
