"""End to end on the coarse scene: FE -> seeding -> coupling -> analysis, and the files a run writes."""
import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import pyvista as pv
from fe_models.mesh import tube_arrays
from matplotlib.pyplot import imread

from multiscale.experiments.pressurization import report_markdown
from multiscale.measures import SERIES_FILE
from multiscale.pipeline import drop_outside_mesh
from multiscale.render import WINDOW_SIZE
from multiscale.scene import load_scene


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "fixed"  # (the folder layout of the pressurisation script)
    res = subprocess.run([sys.executable, "-m", "multiscale", "run", "coarse", "--out", str(out),
                          "--no-progress", "--set", "output.items=['summary','fe_history','bins',"
                          "'table','heatmaps','agents_vtp','radii','renders','agents_series','report']"],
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


@pytest.mark.slow
def test_agents_series_has_one_vtp_per_load_step(coarse_run):
    """agents.pvd: one agents_NNN.vtp per history step (0 = reference), time = pressure in
    kPa, with displacement, the virial tensor and its cylindrical components, layer and
    mobility; the last entry is the final state of agents.vtp."""
    with h5py.File(coarse_run / "fe_history.h5") as f:
        pressure_kpa = f["/steps/pressure_mpa"][...] * 1e3
    entries = ET.parse(coarse_run / SERIES_FILE).getroot().findall("./Collection/DataSet")
    assert [float(e.get("timestep")) for e in entries] == pytest.approx(pressure_kpa, rel=1e-9)
    assert [e.get("file") for e in entries] == [f"agents_{s:03d}.vtp" for s in range(len(pressure_kpa))]
    final = pv.read(coarse_run / "agents.vtp")
    for k, e in enumerate(entries):
        step = pv.read(coarse_run / e.get("file"))
        assert step.n_points == final.n_points
        for name in ["displacement_mm", "circumferential_stress_mpa", "radial_stress_mpa", "axial_stress_mpa",
                     "layer", "radius", "mobile"]:
            assert name in step.point_data, (k, name)
        assert step.point_data["virial_stress_mpa"].shape == (step.n_points, 9)
        if k == 0:
            assert np.abs(step.point_data["displacement_mm"]).max() == 0  # the reference state
    assert np.array_equal(step.points, final.points)
    assert np.array_equal(step.point_data["circumferential_stress_mpa"], final.point_data["circumferential_stress_mpa"])
    assert step.point_data["mobile"].min() == 0  # the lumen agents are fixed at the end only


@pytest.mark.slow
def test_radii_at_every_load_step_end_on_the_final_radii(coarse_run):
    s = json.loads((coarse_run / "summary.json").read_text())
    rows = s["ab"]["radii_per_step"]
    assert [r["step"] for r in rows] == list(range(s["fe"]["load_steps"] + 1))
    last = rows[-1]
    assert (last["ab_inner"], last["ab_outer"]) == (s["ab"]["inner_radius_mm"], s["ab"]["outer_radius_mm"])
    assert (last["fe_inner"], last["fe_outer"]) == (s["fe"]["inner_radius_mm"], s["fe"]["outer_radius_mm"])
    assert rows[0]["ab_inner"] == rows[0]["fe_inner"] == load_scene("coarse")["geometry"]["inner_radius_mm"]
    assert all(b["fe_inner"] > a["fe_inner"] and b["ab_inner"] > a["ab_inner"] for a, b in zip(rows, rows[1:]))
    csv = np.genfromtxt(coarse_run / "radii.csv", delimiter=",", names=True)
    assert csv["ab_outer_mm"][-1] == s["ab"]["outer_radius_mm"]
    assert csv["fe_thickness_mm"] == pytest.approx([r["fe_outer"] - r["fe_inner"] for r in rows])
    assert (coarse_run / "radii.png").is_file()


@pytest.mark.slow
def test_coarse_report_shows_the_pictures(coarse_run):
    report = (coarse_run / "report.md").read_text()
    for name in ["fe_stress.png", "agents_stress.png", "heatmaps.png", "radii.png"]:
        assert f"]({name})" in report, name
    for name in ["fe_stress.png", "agents_stress.png"]:
        assert imread(coarse_run / name).shape[:2] == (WINDOW_SIZE[1], WINDOW_SIZE[0])
    assert "Surface radii at every load step" in report and "| circumferential |" in report
    s = json.loads((coarse_run / "summary.json").read_text())
    assert set(s["render_s"]) == {"fe", "agents"} and s["agents_series_s"] > 0
    # the pressurisation script's report links the same pictures in its case folder
    both = report_markdown({"fixed": s}, "coarse", coarse_run.parent)
    assert "](fixed/fe_stress.png)" in both and "](fixed/radii.png)" in both


def test_coarse_and_default_scenes_write_pictures_and_a_report():
    for name in ["coarse", "default"]:
        items = load_scene(name)["output"]["items"]
        assert {"renders", "radii", "report", "heatmaps"} <= set(items), name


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
