"""The reproduction: the value surface solves the inverse kinematics, and ``armrl reproduce``
writes every output.

The paper (section 4): the evaluation function has two peaks, one at each solution of
the inverse kinematics of the destination, "the inverse kinematics problem for
multi-linked manipulators is automatically solved".  A short but real AHC run must show
that on the default scene.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from armrl.cli import main
from armrl.tools.report import TABLE2_COLUMNS, ik_solutions, peaks, value_surface
from armrl.train.presets import preset
from armrl.train.runs import read_config
from armrl.train.trainer import Trainer


def test_peaks_finds_separate_hills_not_ridges():
    t = np.linspace(-3, 3, 61)
    g1, g2 = np.meshgrid(t, t, indexing="ij")
    v = np.exp(-((g1 - 1) ** 2 + (g2 + 1) ** 2)) + 0.8 * np.exp(-((g1 + 1.5) ** 2 + (g2 - 2) ** 2))
    v += 0.01 * np.sin(40 * g1)  # small ridges on the hillsides
    found = peaks(v, 2)
    np.testing.assert_allclose(t[found[0]], [1, -1], atol=0.11)
    np.testing.assert_allclose(t[found[1]], [-1.5, 2], atol=0.11)


@pytest.mark.slow
def test_value_surface_peaks_at_the_two_inverse_kinematics_solutions():
    trainer = Trainer(preset("ahc-pos", seeds=1, seed=3, trials=5000))
    for _ in range(3):
        rows = trainer.run_cycle()
    assert rows[0]["successes"] > 4000  # it has learned the task
    surf = value_surface(trainer.scene, trainer.agent)
    top = peaks(surf["V"], 2)
    found = np.stack([surf["theta1"][top[:, 0]], surf["theta2"][top[:, 1]]], axis=1)
    ik = ik_solutions(trainer.scene)
    dist = np.linalg.norm(found[:, None, :] - ik[None, :, :], axis=2)  # (peak, solution)
    # the two highest peaks sit on different solutions, each within 0.45 rad of it
    assert {int(np.argmin(dist[0])), int(np.argmin(dist[1]))} == {0, 1}
    assert dist.min(axis=1).max() < 0.45, (found, ik)


def test_reproduce_end_to_end_on_a_tiny_budget(tmp_path, capsys):
    out = tmp_path / "repro"
    code = main(["reproduce", "--out", str(out), "--cycles", "2", "--trials", "60", "--seeds", "2"])
    assert code == 0
    for name in (
        "table2.md",
        "table2.csv",
        "fig2_trajectories.png",
        "fig3_learning.png",
        "fig4_value_surface.png",
        "metrics.csv",
        "value_surface_ahc-pos.npz",
        "value_surface_ahc-tor.npz",
    ):
        assert (out / name).stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "table2.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == TABLE2_COLUMNS
    assert [r["experiment"] for r in rows] == ["ahc-pos", "ahc-tor", "q-pos", "q-tor"]
    for r in rows:
        assert r["seeds"] == "2" and r["cycles"] == "2"
        assert 0 <= float(r["final_successes"]) <= 60
        assert float(r["memory_kib"]) < float(r["paper_memory_k"])
    md = (out / "table2.md").read_text()
    for paper in ("4720", "17.99", "4701", "12.72", "4650", "16.56", "4416", "15.41"):
        assert paper in md
    with np.load(out / "value_surface_ahc-tor.npz", allow_pickle=False) as surf:
        assert set(surf.files) == {"theta1", "theta2", "V"}
        assert surf["V"].shape == (surf["theta1"].size, surf["theta2"].size)
        assert np.isfinite(surf["V"]).all()
    for name in ("ahc-pos", "ahc-tor", "q-pos", "q-tor"):
        run = out / "runs" / name
        assert (run / "agents.npz").exists()
        summary = json.loads((run / "summary.json").read_text())
        # the resolved configuration says how many cycles the budget ran
        assert read_config(run).cycles == summary["cycles"] == summary["config"]["cycles"] == 2
    for r in rows:  # trials to the best level, the cycle they were counted at, the best cycle
        reached = int(r["trials_to_best"]) // 60
        assert (
            f"| {r['trials_to_best']} (cycle {reached}; best: cycle {r['best_cycle']} of 2)" in md
        )
    assert main(["evaluate", str(out / "runs" / "q-tor"), "--trials", "5"]) == 0
    assert "wall time" in capsys.readouterr().out


def test_reproduce_rejects_unknown_experiments(tmp_path, capsys):
    code = main(["reproduce", "--out", str(tmp_path), "--experiments", "ahc-pos,nope"])
    assert code == 2
    assert "experiments: unknown ['nope']" in capsys.readouterr().err


TINY = ["--experiments", "ahc-pos", "--cycles", "1", "--trials", "2", "--seeds", "1"]


def test_reproduce_out_is_treated_like_train_out(tmp_path, capsys):
    """An earlier reproduction is overwritten only with --force; a folder of other files
    never (issue 13)."""
    out = tmp_path / "repro"
    assert main(["reproduce", "--out", str(out), *TINY]) == 0
    first = (out / "metrics.csv").read_bytes()
    capsys.readouterr()
    assert main(["reproduce", "--out", str(out), *TINY]) == 2
    err = capsys.readouterr().err
    assert "already holds a reproduction; use --force" in err and "Traceback" not in err
    assert (out / "metrics.csv").read_bytes() == first  # untouched
    (out / "runs" / "ahc-pos" / "stale.tmp").write_text("")  # not a run file: refused
    assert main(["reproduce", "--out", str(out), "--force", *TINY]) == 2
    assert "not a reproduction (runs/ahc-pos/stale.tmp)" in capsys.readouterr().err
    assert (out / "runs" / "ahc-pos" / "config.toml").is_file()  # nothing was deleted
    (out / "runs" / "ahc-pos" / "stale.tmp").unlink()
    elsewhere = tmp_path / "my_runs" / "q-tor"  # a link out of the folder is never followed
    elsewhere.mkdir(parents=True)
    (elsewhere / "config.toml").write_text("experiment = 'q-tor'\n")
    (out / "runs" / "q-tor").symlink_to(elsewhere)
    assert main(["reproduce", "--out", str(out), "--force", *TINY]) == 2
    assert "runs/q-tor" in capsys.readouterr().err
    assert (elsewhere / "config.toml").is_file()
    (out / "runs" / "q-tor").unlink()
    (out / "fig4_value_surface.png").unlink()  # one missing file: still a reproduction
    assert main(["reproduce", "--out", str(out), "--force", "--experiments", "q-pos",
                 *TINY[2:]]) == 0  # fmt: skip
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["q-pos"]  # ahc-pos is gone
    assert not list(out.glob("value_surface_*.npz"))
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("")
    for extra in ([], ["--force"]):
        assert main(["reproduce", "--out", str(foreign), *extra, *TINY]) == 2
        assert "holds files that are not a reproduction (chapter1.tex)" in capsys.readouterr().err
    assert [p.name for p in foreign.iterdir()] == ["chapter1.tex"]


def test_resume_keeps_the_runs_finished_with_the_same_configuration(tmp_path, capsys):
    """--resume takes a run finished with the same configuration and budget (its agents
    are not trained again and the tables come out the same), trains a run that another
    budget left, and never a run of another configuration."""
    out = tmp_path / "repro"
    two = ["--experiments", "ahc-pos,q-tor", "--cycles", "1", "--trials", "20", "--seeds", "2"]
    assert main(["reproduce", "--out", str(out), *two]) == 0
    agents = {n: (out / "runs" / n / "agents.npz").read_bytes() for n in ("ahc-pos", "q-tor")}
    table = (out / "table2.csv").read_bytes()
    capsys.readouterr()
    assert main(["reproduce", "--out", str(out), "--resume", *two]) == 0
    log = capsys.readouterr().out
    assert log.count("kept: 1 cycles already trained") == 2 and "cycle   1" not in log
    assert (out / "table2.csv").read_bytes() == table  # the greedy evaluation is seeded
    for name, data in agents.items():
        assert (out / "runs" / name / "agents.npz").read_bytes() == data
    # two cycles: neither run is finished under that budget, both are trained again
    assert main(["reproduce", "--out", str(out), "--resume", *two[:2], "--cycles", "2",
                 *two[4:]]) == 0  # fmt: skip
    log = capsys.readouterr().out
    assert "kept" not in log and log.count("cycle   2") == 2
    # another configuration is never taken: Table 1's AHC-POS differs from the preset's
    # (beta), its Q-TOR does not
    assert main(["reproduce", "--out", str(out), "--resume", "--table1", *two[:2],
                 "--cycles", "2", *two[4:]]) == 0  # fmt: skip
    log = capsys.readouterr().out
    assert "ahc-pos  kept" not in log and "ahc-pos  cycle   2" in log
    assert "q-tor    kept: 2 cycles" in log
