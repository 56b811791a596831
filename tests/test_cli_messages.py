"""One clear line for a few of a newcomer's mistakes (issue 13, the parts done so far)."""

from __future__ import annotations

from pathlib import Path

import pytest

from armrl.cli import build_parser, main


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "ahc"
    assert main(["train", "ahc-pos", "--cycles", "1", "--trials", "10", "--out", str(out)]) == 0
    return out


def test_resuming_a_finished_run_says_there_is_nothing_left(finished_run, capsys):
    capsys.readouterr()
    assert main(["train", "--resume", str(finished_run)]) == 0
    out = capsys.readouterr().out
    assert "has done its 1 cycle(s): nothing left to do" in out
    assert "done in" not in out


@pytest.mark.parametrize("trials", ["0", "-5"])
def test_evaluate_refuses_no_trials(finished_run, capsys, trials):
    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", str(finished_run), "--trials", trials])
    assert exit_.value.code == 2
    assert f"argument --trials: must be >= 1, got {trials}" in capsys.readouterr().err


def test_reproduce_checks_the_experiments_before_it_starts(tmp_path, capsys):
    out = tmp_path / "rr"
    assert main(["reproduce", "--experiments", "ahc-pos,nonsense", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and not out.exists()
    assert "experiments: unknown ['nonsense']" in captured.err


def test_help_shows_no_restructured_text():
    assert "``" not in build_parser().format_help()


def test_pybullet_is_a_dependency_of_the_default_install():
    import tomllib

    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert any(d.startswith("pybullet") for d in pyproject["project"]["dependencies"])


def test_packaged_arms_and_scenes_load_by_name_from_any_directory(tmp_path, monkeypatch):
    import armrl
    from armrl.model.data import data_path, packaged_names

    monkeypatch.chdir(tmp_path)
    arms = ["five_link", "four_link", "three_link", "two_link", "two_link_vertical"]
    assert packaged_names("urdf") == arms
    assert packaged_names("scenes") == ["five_link", "four_link", "paper", "three_link", "vertical"]
    assert armrl.load_arm("two_link").path == data_path("urdf", "two_link.urdf")
    assert armrl.load_arm("three_link.urdf").n_joints == 3
    assert armrl.load_scene("three_link").arm.n_joints == 3
    assert armrl.load_scene("paper", urdf="three_link").arm.n_joints == 3
    with pytest.raises(
        armrl.URDFError, match=r"no packaged arm .*\(five_link, four_link, three_link, two_link, "
    ):
        armrl.load_arm("six_link")
    with pytest.raises(
        armrl.SceneError,
        match=r"no packaged scene .*\(five_link, four_link, paper, three_link, vertical\)",
    ):
        armrl.load_scene("nowhere")
    (tmp_path / "two_link").mkdir()  # a file or folder of that name wins over the package
    with pytest.raises(armrl.URDFError):
        armrl.load_arm("two_link")


def test_the_cli_takes_packaged_names(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["train", "ahc-pos", "--scene", "three_link", "--cycles", "1", "--trials", "3"]
    assert main([*args, "--out", str(out)]) == 0
    assert 'scene = "' in (out / "config.toml").read_text()
    assert "three_link.toml" in (out / "config.toml").read_text()
    assert main(["info", "--urdf", "three_link"]) == 0
    assert "3 joints" in capsys.readouterr().out


@pytest.fixture
def paths(tmp_path) -> Path:
    (tmp_path / "afile").write_text("not a folder")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("someone else's")
    return tmp_path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["urdf", "make", "--links", "0", "-o", "{}/m.urdf"], "argument --links: must be >= 1"),
        (["urdf", "make", "--links", "-2", "-o", "{}/m.urdf"], "argument --links: must be >= 1"),
        (["urdf", "make", "--links", "2", "-o", "{}/missing/m.urdf"], "does not exist"),
        (["urdf", "make", "--links", "2", "-o", "{}"], "is a directory; name a file"),
        (["train", "ahc-pos", "--out", "{}/afile/sub"], "afile is a file, not a directory"),
        (["train", "ahc-pos", "--out", "{}/afile"], "exists and is not a directory"),
        (["train", "ahc-pos", "--out", "{}/foreign"], "holds files that are not an armrl run"),
        (["reproduce", "--out", "{}/afile/sub"], "afile is a file, not a directory"),
    ],
)
def test_bad_outputs_are_one_line_before_any_work(paths, capsys, args, message):
    argv = [a.format(paths) for a in args]
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own checks
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert sorted(p.name for p in paths.iterdir()) == ["afile", "foreign"]  # nothing written
    assert [p.name for p in (paths / "foreign").iterdir()] == ["notes.txt"]


def test_view_checks_its_html_path_before_the_replay(finished_run, tmp_path, capsys):
    html = tmp_path / "missing" / "x.html"
    assert main(["view", str(finished_run), "--html", str(html)]) == 2
    captured = capsys.readouterr()
    assert (
        captured.out == "" and "the directory" in captured.err and "does not exist" in captured.err
    )


def test_a_closed_pipe_stops_training_resumably_with_a_failing_status(tmp_path):
    import os
    import subprocess
    import sys

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "armrl.cli", "train", "ahc-pos", "--cycles", "3"]
    cmd += ["--trials", "40", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("armrl train ahc-pos:")
    proc.stdout.close()  # as `| head -1` does
    err = proc.stderr.read()
    assert proc.wait(timeout=600) == 141
    assert "its output was closed" in err and "Traceback" not in err
    assert not (out / "summary.json").exists() or (out / "checkpoint.npz").exists()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    resumed = subprocess.run(
        [sys.executable, "-m", "armrl.cli", "train", "--resume", str(out)],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert resumed.returncode == 0 and (out / "summary.json").exists()


def test_a_cold_kernel_cache_is_announced_once(tmp_path, capsys, monkeypatch):
    """The first run after an install or an edit says that it compiles, and for how long;
    a run whose kernel is cached says nothing (issue 13)."""
    from armrl.train import fused

    argv = ["train", "q-tor", "--cycles", "1", "--trials", "2"]
    assert main([*argv, "--out", str(tmp_path / "warm")]) == 0  # compiles it if need be
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / "cached")]) == 0
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(fused, "compiled", lambda agent: False)  # as with an empty cache
    assert main([*argv, "--out", str(tmp_path / "cold")]) == 0
    err = capsys.readouterr().err
    assert "armrl train: compiling the Q training kernel" in err and "about 15 s" in err
