"""The command line: one-line errors, non-zero exits, and earlier results never touched."""
import os
import stat
import subprocess
import sys

import pytest

from multiscale import cli, outdir
from multiscale.atomic import atomic_path, write_json, write_text
from multiscale.errors import OutputError


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "multiscale", *args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.slow
def test_unknown_scene_key_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[loading]\npresure_kpa = 3.0\n")
    res = run_cli("run", str(bad), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown scene key loading.presure_kpa" in lines[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_occupied_output_folder_is_refused_and_untouched(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{\"earlier\": true}")
    res = run_cli("run", "--out", str(out))
    assert res.returncode == 2
    assert "--overwrite" in res.stderr
    assert (out / "summary.json").read_text() == "{\"earlier\": true}"


def test_failed_run_leaves_earlier_results(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("old")
    (out / outdir.RUN_MARKER).write_text("")

    def boom(scene, stage, comm=None, progress=True, verdict=None, restartable=False):
        (stage / "summary.json").write_text("half")
        raise OutputError("simulated failure after a partial write")

    monkeypatch.setattr("multiscale.pipeline.run_scene", boom)
    code = cli.main(["run", "--out", str(out), "--overwrite", "--no-progress"])
    assert code == 2
    assert (out / "summary.json").read_text() == "old"
    assert not list(tmp_path.glob(".out.staging-*"))


def test_commit_swaps_in_the_new_run(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("old")
    stage = outdir.make_staging(out, "t")
    (stage / "a.txt").write_text("new")
    outdir.commit(stage, out)
    assert (out / "a.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_keys_and_scenes_commands(capsys):
    assert cli.main(["keys"]) == 0
    assert "`loading.pressure_kpa`" in capsys.readouterr().out
    assert cli.main(["scenes"]) == 0
    assert "default" in capsys.readouterr().out


def test_output_file_instead_of_folder(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        outdir.check_target(f, overwrite=True)


@pytest.mark.slow
def test_dry_run_describes_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    res = run_cli("run", "paper_fixed", "--out", str(out), "--dry-run")
    assert res.returncode == 0, res.stderr
    assert "18432 hex cells" in res.stdout and "63936 dofs" in res.stdout
    assert "~1,767,269 of radius 0.015 mm" in res.stdout
    assert not out.exists()


def test_atomic_files_get_ordinary_permissions(tmp_path):
    write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o666 & ~mask


def test_atomic_path_keeps_the_suffix_and_leaves_nothing_on_failure(tmp_path):
    """Writers that choose the format by the suffix (VTK, meshio) see the final one; a
    failed write leaves the earlier file and no temporary."""
    target = tmp_path / "agents.vtp"
    write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".vtp" and tmp.parent == tmp_path
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["agents.vtp"]
    write_json(tmp_path / "s.json", {"a": 1}, fsync=True)
    assert (tmp_path / "s.json").read_text() == '{\n  "a": 1\n}\n'
