"""The pipeline with agents.backend = "lammps" (multiscale.lammps_stage) against the Numba
backend on a scene smaller than `coarse`, and what the backend refuses.

The end-to-end tests are skipped when the LAMMPS venv is absent (``make setup-lammps``)."""
import numpy as np
import pytest

from ab_lammps import runner
from ab_models.errors import ABInputError
from multiscale import lammps_stage, pipeline
from multiscale.errors import SceneError
from multiscale.experiments.lammps_equality import compare, pipeline_run, same_tissue_runs
from multiscale.scene import load_scene

needs_lammps = pytest.mark.skipif(runner.lammps_venv() is None,
                                  reason="no .venv-lammps (make setup-lammps installs the lammps + mpich wheels)")
#: `coarse` cut to 1.5 mm (2 hex layers along x): ~2,000 agents of 0.1 mm, one load step
TINY = ["geometry.length_mm=1.5", "mesh.n_axial=2", "loading.load_steps=2"]


def test_backend_keys_default_and_range():
    s = load_scene("coarse")
    assert s["agents"]["backend"] == "numba" and s["agents"]["lammps_ranks"] == 1
    with pytest.raises(SceneError, match="agents.backend"):
        load_scene("coarse", ['agents.backend="gromacs"'])
    with pytest.raises(SceneError, match="agents.lammps_ranks"):
        load_scene("coarse", ["agents.lammps_ranks=0"])


def test_cli_lammps_ranks(capsys):
    from multiscale import cli
    assert cli.main(["run", "coarse", "--dry-run", "--lammps-ranks", "0"]) == 2
    assert "agents.lammps_ranks" in capsys.readouterr().err
    assert cli.main(["run", "--resume", "nowhere", "--lammps-ranks", "2"]) == 2
    assert "--lammps-ranks: not with --resume" in capsys.readouterr().err


@pytest.mark.parametrize("override, key", [('geometry.sector="quarter"', "geometry.sector"),
                                           ("coupling.mirror_ends=true", "coupling.mirror_ends")])
def test_lammps_refuses_mirror_images(override, key):
    with pytest.raises(SceneError, match=key) as exc:
        load_scene("coarse", ['agents.backend="lammps"', override])
    assert "\n" not in str(exc.value)


def test_missing_venv_is_an_input_error(monkeypatch, tmp_path):
    monkeypatch.setenv("AB_LAMMPS_VENV", str(tmp_path / "nowhere"))
    with pytest.raises(ABInputError, match="make setup-lammps"):
        runner.run_worker(tmp_path, "forces", tmp_path / "out.h5")
    scene = load_scene("coarse", ['agents.backend="lammps"'])
    with pytest.raises(ABInputError, match="make setup-lammps"):
        lammps_stage.check_scene(scene)
    with pytest.raises(ABInputError, match="make setup-lammps"):  # before the FE runs
        pipeline.run_scene(scene, None, progress=False)


@needs_lammps
@pytest.mark.slow
def test_same_tissue_equal_answers_on_1_and_2_ranks():
    """From one Numba-bonded tissue, LAMMPS's drive + equilibration + eq. 4 virial gives the
    Numba bins within 0.5 % of each component's largest bin stress (measured on coarse:
    6e-4) and the radii within 1e-4 mm (measured 3e-7); 1 and 2 ranks alike."""
    runs = same_tissue_runs("coarse", "fixed", (1, 2), TINY)
    assert runs["numba"]["agents"] == runs["lammps1"]["agents"] > 1000
    for key, d in compare(runs).items():
        for c, v in d["stress"].items():
            assert v["bins"] > 5 and v["bins_only_one"] == 0
            assert v["rel_to_max"] <= (1e-8 if key == "lammps1_vs_lammps2" else 5e-3), (key, c, v)
        assert d["inner_radius_diff_mm"] <= 1e-4 and d["outer_radius_diff_mm"] <= 1e-4
    for k in ("lammps1", "lammps2"):
        assert runs[k]["equilibration"]["converged"] and runs[k]["equilibration"]["method"] == "lammps fire"


@needs_lammps
@pytest.mark.slow
def test_same_tissue_equal_answers_volumetric():
    """As above with the shipped media_paper_bonds (volumetric term, K = 1 MPa, by fix
    external), 2 ranks: within 0.5 % of each component's largest bin stress, 1e-4 mm."""
    runs = same_tissue_runs("coarse", "fixed", (2,), TINY + ['agents.calibration="media_paper_bonds"'])
    d = compare(runs)["numba_vs_lammps2"]
    for c, v in d["stress"].items():
        assert v["bins"] > 5 and v["rel_to_max"] <= 5e-3, (c, v)
    assert d["inner_radius_diff_mm"] <= 1e-4 and d["outer_radius_diff_mm"] <= 1e-4


@needs_lammps
@pytest.mark.slow
def test_pipeline_with_both_backends():
    """The whole run: the backends relax the seeded points each on its own path, so the
    bonded tissues differ and the bins agree only to the packing's spread (coarse: up to 16 %
    of a component's largest bin stress); a wrong volume, sign or unit would be far out."""
    numba = pipeline_run("coarse", "fixed", "numba", 1, TINY)
    lmp = pipeline_run("coarse", "fixed", "lammps", 2, TINY)
    assert lmp["lammps"]["drive"]["ranks"] == 2 and lmp["lammps"]["relax"]["ranks"] == 2
    assert lmp["lammps"]["drive"]["equilibrate_iterations"] > 0
    assert abs(lmp["agents"] - numba["agents"]) <= 0.01 * numba["agents"]
    d = compare({"numba": numba, "lammps2": lmp})["numba_vs_lammps2"]
    for c, v in d["stress"].items():
        assert v["rel_to_max"] < 0.3, (c, v)
    assert d["outer_radius_diff_mm"] < 5e-3  # measured 1.1e-3 mm: 1 % of an agent radius
    assert np.isfinite(lmp["inner_mm"])
