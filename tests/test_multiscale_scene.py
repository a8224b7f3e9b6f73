"""Scene loading: defaults, overrides, and one-line errors for bad keys, types and ranges."""
from pathlib import Path

import numpy as np
import pytest

from multiscale.bond_parameters import bond_coefficients
from multiscale.errors import SceneError
from multiscale.scene import SCHEMA, builtin_scenes, defaults, load_scene, markdown_table, scene_keys_document


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_default_scene_loads_and_fills_every_key():
    scene = load_scene()
    for section, keys in SCHEMA.items():
        target = scene if section == "" else scene[section]
        assert set(keys) <= set(target)
    assert scene["loading"]["pressure_kpa"] == pytest.approx(13.332)


def test_every_builtin_scene_is_valid():
    names = builtin_scenes()
    assert "default" in names
    for name in names:
        load_scene(name)


def test_overrides_parse_toml_literals(tmp_path):
    scene = load_scene(None, ["loading.ends=free", "mesh.n_axial=10", "agents.radius_mm=0.05",
                              "output.items=['summary']"])
    assert scene["loading"]["ends"] == "free"
    assert scene["mesh"]["n_axial"] == 10
    assert scene["agents"]["radius_mm"] == 0.05
    assert scene["output"]["items"] == ["summary"]


@pytest.mark.parametrize("text, match", [
    ("[geometry]\nlenght_mm = 3.0\n", "unknown scene key geometry.lenght_mm"),
    ("[geometri]\nlength_mm = 3.0\n", r"unknown scene section \[geometri\]"),
    ("[mesh]\nn_radial = 2.5\n", "mesh.n_radial: expected an integer"),
    ("[loading]\nends = 'clamped'\n", "loading.ends = 'clamped' is out of range"),
    ("[geometry]\ninner_radius_mm = 3.0\n", "inner_radius_mm = 3.0 must be smaller"),
    ("[geometry]\nlength_mm = -1.0\n", "geometry.length_mm = -1.0 is out of range"),
    ("[agents]\ncoefficients_mpa = [0.05, -1, 0, 0, 0, 180]\n", "agents.coefficients_mpa"),
    ("[material]\ncoefficients_mpa = [1, 2, 3, 4, 5, 6, 7]\n", "at most 6"),
    ("[mesh]\nn_circumferential = 30\n", "multiple of 4"),
    ("[output]\nitems = ['summary', 'movie']\n", "output.items"),
    ("[loading\n", "not valid TOML"),
])
def test_bad_scenes_name_the_problem(tmp_path, text, match):
    with pytest.raises(SceneError, match=match):
        load_scene(write(tmp_path, text))


def test_missing_scene_file_is_an_error(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_scene(tmp_path / "nope.toml")


def test_bad_override_is_an_error():
    with pytest.raises(SceneError, match="unknown scene key loading.pressure"):
        load_scene(None, ["loading.pressure=3"])
    with pytest.raises(SceneError, match="expected section.key=value"):
        load_scene(None, ["loading.ends"])


def test_key_table_lists_every_key():
    table = markdown_table()
    n = sum(len(k) for k in SCHEMA.values())
    assert table.count("\n| `") == n
    assert defaults()["analysis"]["bin_mm"] == 0.32


def test_docs_scene_keys_is_current():
    committed = (Path(__file__).resolve().parent.parent / "docs" / "scene-keys.md").read_text()
    assert committed == scene_keys_document(), \
        "docs/scene-keys.md is stale: run python scripts/update_scene_keys.py"


def test_an_old_value_name_names_its_replacement():
    with pytest.raises(SceneError, match="agents.rest_length = 'tissue' is no longer accepted: use 'initial'"):
        load_scene(None, ["agents.rest_length=tissue"])


def test_material_layers_are_tables_with_known_keys(tmp_path):
    good = write(tmp_path, "[[geometry.layers]]\nname = 'intima'\nthickness_mm = 0.14\n"
                           "[[geometry.layers]]\nname = 'media'\nthickness_mm = 0.92\n"
                           "[[material.layers]]\nname = 'intima'\n"
                           "coefficients_mpa = [0.02]\n[[material.layers]]\nname = 'media'\n"
                           "calibration = 'media_paper'\n"
                           "[output]\nitems = ['fe_history']\n")
    scene = load_scene(good)
    assert [l["name"] for l in scene["material"]["layers"]] == ["intima", "media"]
    bad = write(tmp_path, "[[material.layers]]\nname = 'intima'\nstiffness = 3\n")
    with pytest.raises(SceneError, match="material.layers"):
        load_scene(bad)


def test_bond_calibration_must_match_compression_mode():
    """The shipped bond calibrations record their bond_compression; a scene that uses the
    other mode gets a SceneError naming both, not silently mismatched coefficients."""
    odd = load_scene("default", ["agents.calibration=media_paper_bonds"])
    assert odd["agents"]["bond_compression"] == "odd"
    assert bond_coefficients(odd).shape == (6,)
    tension = load_scene("default", ["agents.bond_compression=none", "agents.calibration=media_paper_bonds"])
    with pytest.raises(SceneError, match="bond_compression"):
        bond_coefficients(tension)
    ok = load_scene("default", ["agents.bond_compression=none", "agents.calibration=media_paper_bonds_tension"])
    assert np.all(bond_coefficients(ok) >= 0)
    with pytest.raises(SceneError, match="bond_compression"):
        load_scene("default", ["agents.bond_compression=linear"])
