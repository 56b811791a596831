"""``armrl reproduce --links`` (armrl.tools.links, issue 15): a reproduction per arm, the
comparison table of the arms against the planner-guided reference, the learning figure, the
budgets per arm, the output folder's safety and the checks made before any training."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from armrl.cli import main
from armrl.errors import ConfigError
from armrl.model.scene import load_scene
from armrl.tools import links
from armrl.tools.planner import reference
from armrl.tools.reproduce import prepare_out
from armrl.train.runs import load_run
from armrl.train.trainer import evaluate

PNG = b"\x89PNG\r\n\x1a\n"
PLANNER = {"samples": 300}  # a small roadmap: the test's, not the default


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two arms, two cycles of 20 trials, two seeds, one experiment: seconds."""
    out = tmp_path_factory.mktemp("links") / "out"
    lines: list[str] = []
    result = links.reproduce_links(
        out,
        links=(2, 3),
        cycles=2,
        seeds=2,
        trials=20,
        experiments=("q-pos",),
        greedy_trials=50,
        log=lines.append,
        planner_starts=10,
        planner_options=PLANNER,
    )
    return out, result, lines


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_budgets_per_arm_are_the_issues():
    assert {n: (arm.scene, arm.quick, arm.paper) for n, arm in links.ARMS.items()} == {
        2: ("paper", None, None),  # reproduce's own quick (4) and paper rules
        3: ("three_link", 2, 20),
        4: ("four_link", 2, 60),
        5: ("five_link", 2, 20),
    }
    for n in links.ARMS:
        path = links.scene_path(n)
        assert load_scene(path).arm.n_joints == n
    assert links.scene_path(2) is None  # the two-link arm runs as a plain reproduction


def test_every_file_is_written(run):
    out, _, lines = run
    for name in links.OUTPUTS:
        assert (out / name).is_file(), name
    assert (out / "links_learning.png").read_bytes()[:8] == PNG
    for n in (2, 3):
        arm = out / f"{n}-link"
        for name in ("table2.md", "table2.csv", "metrics.csv", "fig3_learning.png"):
            assert (arm / name).is_file(), f"{arm.name}/{name}"
        assert (arm / "fig2_trajectories.png").read_bytes()[:8] == PNG
        assert (arm / "runs" / "q-pos" / "agents.npz").is_file()
    assert (out / "2-link" / "fig4_value_surface.png").exists() is False  # no AHC run
    assert any(line.startswith("[3 links] planner: ") for line in lines)
    assert sorted(p.name for p in out.iterdir()) == ["2-link", "3-link", *sorted(links.OUTPUTS)]


def test_csv_rows_agree_with_the_runs(run):
    out, result, _ = run
    rows = read_csv(out / "links.csv")
    assert list(rows[0]) == list(links.COLUMNS)
    assert [(r["links"], r["experiment"]) for r in rows] == [("2", "q-pos"), ("3", "q-pos")]
    for r in rows:
        n = int(r["links"])
        arm = out / f"{n}-link"
        assert int(r["training_trials"]) == 2 * 20 and int(r["seeds"]) == 2
        last = [m for m in read_csv(arm / "metrics.csv") if int(m["cycle"]) == 2]
        assert float(r["final_successes"]) == pytest.approx(
            np.mean([float(m["successes"]) for m in last]), rel=1e-5
        )
        # the greedy successes of each seed: the saved agents evaluated again
        config, scene, agent = load_run(arm / "runs" / "q-pos")
        greedy = evaluate(scene, agent, config.control, 50, greedy=True)
        seeds = [float(v) for v in r["greedy_successes_seeds"].split(";")]
        assert seeds == list(greedy["successes"])
        assert float(r["greedy_successes"]) == pytest.approx(np.mean(seeds), rel=1e-5)
        assert (float(r["greedy_successes_min"]), float(r["greedy_successes_max"])) == (
            min(seeds),
            max(seeds),
        )
        assert float(r["greedy_steps"]) == pytest.approx(np.mean(greedy["mean_steps"]), rel=1e-5)
        # the planner's reference from the same starts, and the ratio
        planned = reference(scene, starts=10, **PLANNER).summary()
        assert float(r["planner_steps"]) == pytest.approx(planned["mean_steps"], rel=1e-5)
        assert int(r["planner_successes"]) == planned["successes"] > 0
        ratio = float(r["greedy_steps"]) / float(r["planner_steps"])
        assert float(r["steps_ratio"]) == pytest.approx(ratio, rel=1e-4)
        # trials to the best level and memory: the arm's own Table 2 and summary
        table2 = read_csv(arm / "table2.csv")[0]
        assert r["trials_to_best"] == table2["trials_to_best"]
        summary = json.loads((arm / "runs" / "q-pos" / "summary.json").read_text())
        assert float(r["memory_kib"]) == pytest.approx(summary["memory_bytes"] / 1024, rel=1e-5)
    assert result["rows"][1]["memory_kib"] > result["rows"][0]["memory_kib"]  # 3 links: more


def test_markdown_states_budget_seeds_times_and_planner(run):
    out, _, _ = run
    text = (out / "links.md").read_text()
    assert "Budget `quick`, cycles of 20 trials; 2 seeds per experiment" in text
    assert "| 3 | Q-POS | 40 |" in text
    assert "| 2 | paper | 2 (--cycles) |" in text and "| 3 | three_link | 2 (--cycles) |" in text
    assert "samples 300" in text and "max_delta 0.4" in text
    assert "within 98% of the best cycle" in text


def test_learning_figure_has_a_panel_per_arm():
    rows = [{"cycle": c, "seed": s, "successes": 10 * c + s} for c in (1, 2, 3) for s in (0, 1)]
    arm = {"result": {"results": {"q-pos": {"rows": rows, "trials": 50}}}, "rows": [{"seeds": 2}]}
    fig = links.draw_learning(dict.fromkeys((2, 3, 4, 5), arm))
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in shown] == [
        "2 links (paper), 2 seeds",
        "3 links (three_link), 2 seeds",
        "4 links (four_link), 2 seeds",
        "5 links (five_link), 2 seeds",
    ]
    line = shown[0].get_lines()[0]
    np.testing.assert_array_equal(line.get_xdata(), [50, 100, 150])  # training trials
    np.testing.assert_array_equal(line.get_ydata(), [10.5, 20.5, 30.5])  # seed means
    assert shown[0].get_xlabel() == "training trials per seed"


def test_the_output_folder_is_checked_and_only_own_files_are_deleted(run, tmp_path):
    out, _, _ = run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    with pytest.raises(ConfigError, match="already holds a reproduction"):
        prepare_out(copy, parts=("2-link", "3-link"), files=links.OUTPUTS)
    (copy / "3-link" / "notes.txt").write_text("mine\n")
    with pytest.raises(ConfigError, match="3-link/notes.txt"):
        prepare_out(copy, force=True, parts=("2-link", "3-link"), files=links.OUTPUTS)
    assert (copy / "links.csv").is_file()  # nothing deleted
    (copy / "3-link" / "notes.txt").unlink()
    with pytest.raises(ConfigError, match="not a reproduction"):  # a links folder is not
        prepare_out(copy, force=True)  # a plain reproduction's
    prepare_out(copy, force=True, parts=("2-link", "3-link"), files=links.OUTPUTS)
    assert list(copy.iterdir()) == []


def test_checks_come_before_any_training(tmp_path):
    def no_work(line):
        raise AssertionError(f"work started: {line}")

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("\\documentclass{article}\n")
    bad = [
        ({"links": (2, 7)}, "unknown \\[7\\]"),
        ({"links": (3, 3)}, "named twice"),
        ({"links": ()}, "links: none"),
        ({"experiments": ("q-pos", "nonsense")}, "experiments"),
        ({"budget": "huge"}, "budget"),
        ({"seeds": 0}, "seeds"),
        ({"trials": 0}, "trials"),
        ({"planner_starts": 0}, "planner_starts"),
        ({"planner_options": {"bogus": 1}}, "planner options"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ConfigError, match=message):
            links.reproduce_links(tmp_path / "new", log=no_work, **{"links": (2, 3), **kwargs})
        assert not (tmp_path / "new").exists()
    with pytest.raises(ConfigError, match="thesis.tex"):
        links.reproduce_links(foreign, links=(3,), log=no_work)
    assert [p.name for p in foreign.iterdir()] == ["thesis.tex"]


@pytest.mark.parametrize(
    "argv",
    [
        ["--links", "7"],
        ["--links", "x"],
        ["--links", "3,3"],
        ["--links", ""],
        ["--links", "2,,3"],
        ["--links", "3", "--scene", "paper"],
    ],
)
def test_bad_links_on_the_command_line_are_usage_errors(argv, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["reproduce", "--out", str(tmp_path / "out"), *argv])
    assert done.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--links" in err
    assert not (tmp_path / "out").exists()


def test_planner_starts_without_links_is_refused(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "o"), "--planner-starts", "5"]) == 2
    assert "--planner-starts" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_command_line_runs_an_arm(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["reproduce", "--links", "3", "--experiments", "q-pos", "--seeds", "1"]
    argv += ["--cycles", "1", "--trials", "5", "--planner-starts", "3", "--out", str(out)]
    assert main(argv) == 0
    assert "| 3 | Q-POS | 5 |" in capsys.readouterr().out
    rows = read_csv(out / "links.csv")
    assert [(r["links"], r["planner_starts"], r["greedy_trials"]) for r in rows] == [
        ("3", "3", "1000")
    ]
    assert main(argv) == 2  # an earlier reproduction: --force, or another folder
    assert main([*argv, "--force"]) == 0
