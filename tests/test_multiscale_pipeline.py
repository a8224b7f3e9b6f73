"""End to end on the coarse scene: FE -> seeding -> coupling -> analysis, and the files a run writes."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
from fe_models.mesh import tube_arrays

from multiscale.pipeline import drop_outside_mesh
from multiscale.scene import load_scene


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "coarse"
    res = subprocess.run([sys.executable, "-m", "multiscale", "run", "coarse", "--out", str(out),
                          "--no-progress", "--set", "output.items=['summary','fe_history','bins',"
                          "'table','heatmaps','agents_vtp']"],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return out


@pytest.mark.slow
def test_run_writes_the_asked_for_files(coarse_run):
    for name in ["summary.json", "fe_history.h5", "bins.csv", "table.md", "heatmaps.png",
                 "agents.vtp"]:
        assert (coarse_run / name).is_file(), name
    assert not (coarse_run / "fe.xdmf").exists()  # not asked for


@pytest.mark.slow
def test_summary_has_every_block(coarse_run):
    s = json.loads((coarse_run / "summary.json").read_text())
    for key in ["scene", "package_version", "geometry", "material", "fe", "ab", "stress", "wall_s"]:
        assert key in s, key
    for key in ["cells", "dofs", "load_steps", "newton_iterations", "inner_radius_mm",
                "outer_radius_mm", "pressure_mpa", "ends", "wall_s"]:
        assert key in s["fe"], key
    for key in ["agents", "bonds", "inner_radius_mm", "outer_radius_mm", "wall_s"]:
        assert key in s["ab"], key
    # the history is named relative to the run folder (the run was staged, then renamed)
    assert (coarse_run / s["fe"]["history"]).is_file()
    for comp in ["circumferential", "radial", "axial"]:
        for key in ["fe_mean_mpa", "ab_mean_mpa", "average_inaccuracy_pct", "robust_inaccuracy_pct"]:
            assert np.isfinite(s["stress"][comp][key]), (comp, key)
    scene = load_scene("coarse")
    assert s["fe"]["cells"] == 2 * 16 * 6
    # The lumen widens and the tube is in tension circumferentially in both models.
    assert s["fe"]["inner_radius_mm"] > scene["geometry"]["inner_radius_mm"]
    assert s["ab"]["inner_radius_mm"] > scene["geometry"]["inner_radius_mm"]
    assert s["stress"]["circumferential"]["fe_mean_mpa"] > 0
    assert s["stress"]["circumferential"]["ab_mean_mpa"] > 0
    assert s["stress"]["radial"]["fe_mean_mpa"] < 0


@pytest.mark.slow
def test_history_file_layout(coarse_run):
    with h5py.File(coarse_run / "fe_history.h5") as f:
        nodes = f["/mesh/nodes"][...]
        cells = f["/mesh/cells"][...]
        load = f["/steps/load"][...]
        disp = f["/steps/displacement"][...]
        assert cells.shape[1] == 8 and cells.max() < len(nodes)
        assert load[0] == 0 and load[-1] == pytest.approx(1.0)
        assert disp.shape == (len(load), len(nodes), 3)
        assert np.all(disp[0] == 0)
        assert f["/cells/stress"].shape == (len(cells), 3, 3)


def test_agents_outside_a_coarse_faceted_wall_are_dropped():
    """On a coarse tube the outer circle bulges past the faces (sag 0.044 mm at 16 cells
    around): points there beyond the snap distance are dropped, points inside or within it
    kept (and the sliver is where the dropped ones are)."""
    nodes, cells = tube_arrays(1.0, 1.26, 2.32, 2, 16, 4)
    rng = np.random.default_rng(0)
    n = 4000
    r = rng.uniform(1.3, 2.32, n)
    t = rng.uniform(0, 2 * np.pi, n)
    pts = np.column_stack([rng.uniform(0.0, 1.0, n), r * np.cos(t), r * np.sin(t)])
    kept, dropped = drop_outside_mesh(pts, nodes, cells, 0.01)
    assert dropped > 0 and len(kept) + dropped == n
    rk = np.hypot(kept[:, 1], kept[:, 2])
    kept_rows = {tuple(k) for k in kept}
    lost = np.array([p for p in pts if tuple(p) not in kept_rows])
    assert np.hypot(lost[:, 1], lost[:, 2]).min() > 2.32 * np.cos(np.pi / 16)  # only the outer sliver
    same, none = drop_outside_mesh(kept, nodes, cells, 0.01)
    assert none == 0 and len(same) == len(kept)
    assert rk.max() <= 2.32 + 1e-9
