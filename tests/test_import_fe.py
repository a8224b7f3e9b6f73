"""`multiscale import-fe` and `coupling.fe_history`: an FE history exported as an XDMF time
series, a .pvd/.vtu series and a mesh + per-step CSVs comes back as the same fe_history.h5;
bad files give one line naming the file and step; a scene driven by an imported history runs
no FE and gives the tables of the run with the FE stage."""
import json
import subprocess
import sys

import meshio
import meshio.xdmf
import numpy as np
import pytest

import coupling
from coupling.import_fe import VTK_TO_DOLFINX_HEX, import_fe, surface_radii_per_step
from multiscale.cli import main
from multiscale.errors import SceneError
from multiscale.exact_history import exact_tube_history
from multiscale.import_fe import check_history_against_scene
from multiscale.scene import load_scene

DOLFINX_TO_VTK = np.argsort(VTK_TO_DOLFINX_HEX)
FIELDS = ("nodes", "cells", "load", "pressure_mpa", "displacement", "inner_radius_mm",
          "outer_radius_mm", "stress", "centre_deformed")


def _hex_block(history):
    return [("hexahedron", history.cells[:, DOLFINX_TO_VTK])]


def _final_cells(history):
    """The last step's cell data: Cauchy stress (E,9) and the deformed cell centres."""
    return {"stress": [history.stress.reshape(-1, 9)], "centre_deformed": [history.centre_deformed]}


def export_xdmf(history, folder, with_stress=True):
    """The history as meshio's XDMF time series, time = pressure in kPa (meshio writes the
    .h5 beside the working folder: the tests run in ``folder``)."""
    path = folder / "series.xdmf"
    with meshio.xdmf.TimeSeriesWriter(str(path)) as w:
        w.write_points_cells(history.nodes, _hex_block(history))
        for k in range(history.n_steps):
            last = k == history.n_steps - 1 and with_stress
            w.write_data(history.pressure_mpa[k] * 1e3, point_data={"displacement": history.displacement[k]},
                         cell_data=_final_cells(history) if last else {})
    return path


def export_vtu_series(history, folder, steps=None):
    """One .vtu per step and a .pvd collection naming them with their pressures (kPa)."""
    steps = range(history.n_steps) if steps is None else steps
    entries = []
    for k in steps:
        name = f"step{k}.vtu"
        cell_data = _final_cells(history) if k == history.n_steps - 1 else {}
        meshio.write(folder / name, meshio.Mesh(history.nodes, _hex_block(history),
                                                point_data={"displacement": history.displacement[k]},
                                                cell_data=cell_data))
        entries.append(f'<DataSet timestep="{float(history.pressure_mpa[k]) * 1e3!r}" file="{name}"/>')
    pvd = folder / "series.pvd"
    pvd.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1"><Collection>\n'
                   + "\n".join(entries) + "\n</Collection></VTKFile>\n")
    return pvd, [folder / f"step{k}.vtu" for k in steps]


def export_mesh_csv(history, folder, node_ids=False, seed=0):
    """The reference mesh (.vtu with the final cell stress) and one CSV per step (header,
    rows ux,uy,uz in node order, or node,ux,uy,uz with Abaqus 1-based labels, shuffled)."""
    mesh = folder / "mesh.vtu"
    meshio.write(mesh, meshio.Mesh(history.nodes, _hex_block(history),
                                   cell_data=_final_cells(history)))
    rng = np.random.default_rng(seed)
    csvs = []
    for k in range(history.n_steps):
        u = history.displacement[k]
        path = folder / f"u{k}.csv"
        if node_ids:
            order = rng.permutation(len(u))
            rows = [f"{i + 1},{float(u[i, 0])!r},{float(u[i, 1])!r},{float(u[i, 2])!r}" for i in order]
            path.write_text("node,ux,uy,uz\n" + "\n".join(rows) + "\n")
        else:
            path.write_text("ux,uy,uz\n" + "\n".join(f"{a!r},{b!r},{c!r}" for a, b, c in u.tolist()) + "\n")
        csvs.append(path)
    return [mesh] + csvs


@pytest.fixture(scope="module")
def exact_history():
    return exact_tube_history([0.0354], 4.5, 1.26, 2.32, 0.013332, "fixed", n_radial=2,
                              n_circumferential=16, n_axial=6, load_steps=2)


def _assert_same_history(imported, original, radii_exact=False):
    for name in ("nodes", "cells", "displacement", "stress"):
        assert np.abs(getattr(imported, name) - getattr(original, name)).max() <= 1e-12, name
    assert np.abs(imported.load - original.load).max() <= 1e-15
    assert np.abs(imported.pressure_mpa - original.pressure_mpa).max() <= 1e-15
    assert np.array_equal(imported.centre_deformed, original.centre_deformed)
    if radii_exact:  # the FE stage's rule (mean over the surface nodes): the same numbers
        assert np.array_equal(imported.inner_radius_mm, original.inner_radius_mm)
        assert np.array_equal(imported.outer_radius_mm, original.outer_radius_mm)


def _nodal_radii(history):
    r0 = np.hypot(history.nodes[:, 1], history.nodes[:, 2])
    X = history.nodes[None] + history.displacement
    r = np.hypot(X[..., 1], X[..., 2])
    return r[:, np.isclose(r0, 1.26)].mean(axis=1), r[:, np.isclose(r0, 2.32)].mean(axis=1)


def test_xdmf_series_round_trip(exact_history, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "imported.h5"
    assert main(["import-fe", str(export_xdmf(exact_history, tmp_path)), "--out", str(out),
                 "--times-are-kpa"]) == 0
    back = coupling.read_fe_history(out)
    _assert_same_history(back, exact_history)
    inner, outer = _nodal_radii(exact_history)
    assert np.abs(back.inner_radius_mm - inner).max() <= 1e-14
    assert np.abs(back.outer_radius_mm - outer).max() <= 1e-14
    assert back.attrs["ends"] == "fixed" and back.attrs["sector"] == "full"
    assert back.attrs["source"] == "series.xdmf" and back.attrs["units"] == "mm, N, MPa"
    assert back.has_stress


def test_pvd_and_vtu_series_and_mesh_with_csvs(exact_history, tmp_path):
    pvd, vtus = export_vtu_series(exact_history, tmp_path)
    _assert_same_history(import_fe([pvd], times_are_kpa=True), exact_history)
    kpa = exact_history.pressure_mpa * 1e3
    _assert_same_history(import_fe(vtus, pressure_kpa=kpa), exact_history)
    for ids in (False, True):
        folder = tmp_path / f"csv{ids}"
        folder.mkdir()
        _assert_same_history(import_fe(export_mesh_csv(exact_history, folder, node_ids=ids), pressure_kpa=kpa),
                             exact_history)


def test_reference_step_is_prepended_and_free_ends_found(tmp_path):
    free = exact_tube_history([0.0354], 4.5, 1.26, 2.32, 0.013332, "free", n_radial=2,
                              n_circumferential=16, n_axial=6, load_steps=2)
    _, vtus = export_vtu_series(free, tmp_path, steps=[1, 2])  # no reference state in the source
    h = import_fe(vtus, pressure_kpa=free.pressure_mpa[1:] * 1e3)
    _assert_same_history(h, free)
    assert h.attrs["ends"] == "free"
    with pytest.raises(coupling.CouplingError, match="--ends fixed disagrees"):
        import_fe(vtus, pressure_kpa=free.pressure_mpa[1:] * 1e3, ends="fixed")


def test_surface_radii_follow_the_surface_nodes(exact_history):
    inner, outer = surface_radii_per_step(exact_history.nodes, exact_history.displacement)
    assert np.allclose(inner, exact_history.inner_radius_mm, rtol=0, atol=2e-4)  # faceting of 16 cells around
    ref_inner, ref_outer = _nodal_radii(exact_history)
    assert np.abs(inner - ref_inner).max() < 1e-14 and np.abs(outer - ref_outer).max() < 1e-14
    assert inner[0] == pytest.approx(1.26, abs=1e-14) and outer[0] == pytest.approx(2.32, abs=1e-14)


def _cli_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("multiscale: error: "), err
    return err[0]


def test_bad_sources_exit_2_naming_file_and_step(exact_history, tmp_path, capsys):
    kpa = ",".join(repr(float(p) * 1e3) for p in exact_history.pressure_mpa)
    out = str(tmp_path / "h.h5")
    # wrong cell type
    tet = tmp_path / "tet.vtu"
    meshio.write(tet, meshio.Mesh(exact_history.nodes[:4], [("tetra", np.array([[0, 1, 2, 3]]))],
                                  point_data={"displacement": np.zeros((4, 3))}))
    assert "tet.vtu: holds tetra cells" in _cli_error(capsys, ["import-fe", str(tet), "--out", out, "--pressure-kpa", "1"])
    # steps with different node counts
    _, vtus = export_vtu_series(exact_history, tmp_path)
    small = exact_tube_history([0.0354], 4.5, 1.26, 2.32, 0.013332, "fixed", n_radial=1,
                               n_circumferential=16, n_axial=6, load_steps=2)
    meshio.write(vtus[2], meshio.Mesh(small.nodes, _hex_block(small), point_data={"displacement": small.displacement[2]}))
    line = _cli_error(capsys, ["import-fe", *map(str, vtus), "--out", out, "--pressure-kpa", kpa])
    assert "step2.vtu: step 2 has 224 nodes" in line
    # NaN in a step
    _, vtus = export_vtu_series(exact_history, tmp_path)
    bad = exact_history.displacement[1].copy()
    bad[5, 1] = np.nan
    meshio.write(vtus[1], meshio.Mesh(exact_history.nodes, _hex_block(exact_history), point_data={"displacement": bad}))
    assert "step1.vtu: step 1: point data 'displacement' holds NaN" in _cli_error(
        capsys, ["import-fe", *map(str, vtus), "--out", out, "--pressure-kpa", kpa])
    # missing field
    assert "step0.vtu: step 0: no point data 'u'" in _cli_error(
        capsys, ["import-fe", *map(str, vtus), "--out", out, "--pressure-kpa", kpa, "--displacement-name", "u"])
    # a CSV with a row missing, and a pressure list of the wrong length
    files = export_mesh_csv(exact_history, tmp_path)
    files[2].write_text("\n".join(files[2].read_text().splitlines()[:-1]) + "\n")
    assert "u1.csv: step 1: 335 nodes, the mesh has 336" in _cli_error(
        capsys, ["import-fe", *map(str, files), "--out", out, "--pressure-kpa", kpa])
    _, vtus = export_vtu_series(exact_history, tmp_path)
    assert "--pressure-kpa has 2 values for 3 steps" in _cli_error(
        capsys, ["import-fe", *map(str, vtus), "--out", out, "--pressure-kpa", "1,2"])
    assert not (tmp_path / "h.h5").exists()
    # the output: a folder, or an existing file without --overwrite
    assert "is a folder" in _cli_error(capsys, ["import-fe", *map(str, vtus), "--out", str(tmp_path),
                                                "--pressure-kpa", kpa])
    (tmp_path / "h.h5").write_text("old")
    assert "already exists" in _cli_error(capsys, ["import-fe", *map(str, vtus), "--out", out, "--pressure-kpa", kpa])
    assert (tmp_path / "h.h5").read_text() == "old"


def test_history_without_stress_gives_radii_only(exact_history, tmp_path):
    _, vtus = export_vtu_series(exact_history, tmp_path, steps=[0, 1])
    h = import_fe(vtus, pressure_kpa=[0.0, 6.666])
    assert not h.has_stress
    vertex_mean = (exact_history.nodes + exact_history.displacement[1])[exact_history.cells].mean(axis=1)
    assert np.array_equal(h.centre_deformed, vertex_mean)  # no centres in the source: x(1/2, 1/2, 1/2)
    coupling.write_fe_history(tmp_path / "h.h5", h)
    back = coupling.read_fe_history(tmp_path / "h.h5")
    assert not back.has_stress and np.isnan(back.stress).all()
    scene = load_scene("coarse", [f"coupling.fe_history='{tmp_path / 'h.h5'}'", "loading.pressure_kpa=6.666"])
    with pytest.raises(SceneError, match="output.items: bins, heatmaps, renders, report, table need the FE cell stress"):
        check_history_against_scene(scene, back, tmp_path / "h.h5")
    scene["output"]["items"] = ["summary", "fe_history", "radii"]
    check_history_against_scene(scene, back, tmp_path / "h.h5")


@pytest.mark.parametrize("override, key", [
    ("geometry.inner_radius_mm=1.25", "geometry.inner_radius_mm"),
    ("geometry.length_mm=4.0", "geometry.length_mm"),
    ("loading.ends='free'", "loading.ends"),
    ("loading.pressure_kpa=10.0", "loading.pressure_kpa"),
    ("output.items=['summary','fe_xdmf']", "output.items"),
])
def test_scene_must_agree_with_the_imported_history(exact_history, override, key):
    scene = load_scene("coarse", [override])
    with pytest.raises(SceneError, match=f"^{key}"):
        check_history_against_scene(scene, exact_history, "h.h5")
    check_history_against_scene(load_scene("coarse"), exact_history, "h.h5")


def _run(scene_args, out):
    res = subprocess.run([sys.executable, "-m", "multiscale", "run", "coarse", "--out", str(out), "--no-progress",
                          *scene_args], capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def _table(out):
    """table.md without its provenance footer (which names the run's time and command)."""
    text = (out / "table.md").read_text()
    assert "_Provenance:" in text
    return text.split("_Provenance:")[0]


@pytest.mark.slow
def test_round_trip_of_our_fe_output_gives_identical_agent_tables(tmp_path, monkeypatch):
    """Coarse scene with the FE stage -> export its history as XDMF, VTU series and mesh +
    CSVs -> import -> displacements equal to 1e-12; the runs driven by the XDMF and the CSV
    imports write the same table.md and summary stress numbers as the FE run."""
    monkeypatch.chdir(tmp_path)
    fe_summary = _run([], tmp_path / "fe")
    original = coupling.read_fe_history(tmp_path / "fe" / "fe_history.h5")
    kpa = original.pressure_mpa * 1e3
    pvd, _ = export_vtu_series(original, tmp_path)
    _assert_same_history(import_fe([pvd], times_are_kpa=True), original, radii_exact=True)
    sources = {"xdmf": [export_xdmf(original, tmp_path)], "csv": export_mesh_csv(original, tmp_path, node_ids=True)}
    for name, files in sources.items():
        history = tmp_path / f"{name}.h5"
        args = ["--times-are-kpa"] if name == "xdmf" else ["--pressure-kpa", ",".join(repr(float(p)) for p in kpa)]
        assert main(["import-fe", *map(str, files), "--out", str(history), *args]) == 0
        _assert_same_history(coupling.read_fe_history(history), original, radii_exact=True)
        summary = _run(["--set", f"coupling.fe_history='{history}'"], tmp_path / name)
        assert _table(tmp_path / name) == _table(tmp_path / "fe"), name
        assert summary["stress"] == fe_summary["stress"], name
        assert summary["ab"]["agents"] == fe_summary["ab"]["agents"]
        assert summary["fe"]["imported_from"] == str(history)
        assert (tmp_path / name / "fe_history.h5").is_file()  # the coarse scene asks for it


def test_run_with_a_missing_or_contradicting_history_stops_before_any_work(exact_history, tmp_path, capsys):
    out = str(tmp_path / "out")
    line = _cli_error(capsys, ["run", "coarse", "--out", out, "--no-progress",
                               "--set", f"coupling.fe_history='{tmp_path / 'missing.h5'}'"])
    assert line.startswith("multiscale: error: coupling.fe_history: FE history file") and "does not exist" in line
    coupling.write_fe_history(tmp_path / "h.h5", exact_history)
    line = _cli_error(capsys, ["run", "coarse", "--out", out, "--no-progress", "--set", "loading.ends='free'",
                               "--set", f"coupling.fe_history='{tmp_path / 'h.h5'}'"])
    assert line.startswith("multiscale: error: loading.ends = 'free' disagrees with coupling.fe_history")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.h5"]  # no output folder, no staging left
