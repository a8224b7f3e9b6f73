"""multiscale.experiments.slab_profile: stresses grouped by distance from the end planes."""

import numpy as np
import pytest

pytest.importorskip("pyvista")
import ab_models  # noqa: E402
from multiscale.experiments import slab_profile  # noqa: E402


def _write_run(folder, x, stress):
    """A run folder with agents.vtp: agents at reference x (y, z on a ring), given stresses."""
    folder.mkdir()
    n = len(x)
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ref = np.column_stack([x, 1.5 * np.cos(th), 1.5 * np.sin(th)])
    t = ab_models.make_tissue(ref + [0.001, 0.0, 0.0], 0.01, cutoff=1.0)
    disp = t.positions - ref[t.order]
    data = {f"{k}_stress_mpa": stress[k][t.order] for k in slab_profile.COMPONENTS}
    data["displacement_mm"] = disp
    ab_models.write_vtp(folder / "agents.vtp", t, data)


def test_profile_groups_by_distance_from_the_planes(tmp_path):
    x_slab = np.array([0.0, 0.0, 0.01, 0.32, 0.63, 0.64])
    s_slab = {k: np.where(np.minimum(x_slab, 0.64 - x_slab) < 0.005, 2e-3, 1e-3) for k in slab_profile.COMPONENTS}
    x_full = np.array([0.0, 1.932, 2.0, 2.25, 2.5, 2.568, 4.5])
    s_full = {k: np.full(len(x_full), 1e-3) for k in slab_profile.COMPONENTS}
    _write_run(tmp_path / "slab", x_slab, s_slab)
    _write_run(tmp_path / "full", x_full, s_full)
    res = slab_profile.profile(tmp_path / "slab", tmp_path / "full")
    assert res["slab_agents"] == 6 and res["full_window_agents"] == 5   # 1.932 .. 2.568 mm
    first = res["rows"][0]
    assert first["slab_agents"] == 3 and first["full_agents"] == 2     # on the planes / the window edges
    for k in slab_profile.COMPONENTS:
        assert first[k]["slab_kpa"] == pytest.approx(2.0) and first[k]["ratio"] == pytest.approx(2.0)
    assert res["rows"][1]["slab_agents"] == 2                           # x = 0.01, 0.63
    md = slab_profile.markdown(res)
    assert "0.000–0.005" in md


def test_missing_vtp_is_a_clear_error(tmp_path):
    (tmp_path / "slab").mkdir()
    with pytest.raises(SystemExit, match="agents_vtp"):
        slab_profile.profile(tmp_path / "slab", tmp_path / "slab")
