"""Figures 2 to 4 and Table 2 say what they show without the text (issue 13).

Each figure is built by a ``draw_fig*`` function of :mod:`armrl.tools.report` and read
back from the matplotlib objects: axis labels with units, legend entries, the colorbar,
integer cycle ticks, the paper's reference levels and the named IK solutions; Table 2
compares the paper's successes with counts of the same number of trials.
"""

from __future__ import annotations

import csv

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.patches import Circle
from matplotlib.ticker import MaxNLocator

from armrl.learn.agents import select_lanes
from armrl.model.scene import load_scene
from armrl.sim import GOAL, TIMEOUT
from armrl.tools import report
from armrl.tools.report import (
    COLOURS,
    PAPER_TABLE2,
    draw_fig2,
    draw_fig3,
    draw_fig4,
    ik_solutions,
    table2_markdown,
    table2_rows,
    value_surface,
    write_table2,
)
from armrl.train.presets import preset
from armrl.train.trainer import Trainer

TRIALS = 500


def metric_rows(name: str, cycles: int = 3, seeds: int = 2, trials: int = TRIALS) -> list[dict]:
    """Metric rows of one experiment as the trainer writes them (``metrics.csv``)."""
    rows = []
    for cycle in range(1, cycles + 1):
        for seed in range(seeds):
            successes = int(trials * (0.5 + 0.1 * cycle)) + 2 * seed
            steps = int(trials * (30 - 4 * cycle + seed))
            rows.append(
                {
                    "experiment": name,
                    "seed": seed,
                    "cycle": cycle,
                    "trials": trials,
                    "successes": successes,
                    "steps": steps,
                    "mean_steps": steps / trials,
                }
            )
    return rows


def results(names=("ahc-pos", "q-tor"), trials: int = TRIALS) -> dict[str, dict]:
    return {
        name: {
            "rows": metric_rows(name, trials=trials),
            "trials": trials,
            "greedy": {"successes": np.array([900.0, 910.0]), "mean_steps": np.array([14.0, 15])},
            "memory": 300 * 1024,
        }
        for name in names
    }


def legend_texts(legend) -> list[str]:
    return [t.get_text() for t in legend.get_texts()]


def labelled(ax, label: str):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return line


@pytest.fixture(scope="module")
def scene():
    return load_scene(None)


@pytest.fixture(scope="module")
def untrained():
    """An untrained AHC-TOR learner of the paper scene and its control."""
    trainer = Trainer(preset("ahc-tor", seeds=1, trials=1))
    return trainer.agent, trainer.config.control


def test_fig3_labels_integer_cycles_and_the_papers_levels():
    res = results()
    fig = draw_fig3(res)
    try:
        succ_ax, steps_ax = fig.axes[:2]
        for ax in (succ_ax, steps_ax):
            assert ax.get_xlabel() == f"training cycle ({TRIALS} trials each)"
            locator = ax.xaxis.get_major_locator()
            assert isinstance(locator, MaxNLocator)
            ticks = ax.get_xticks()
            np.testing.assert_array_equal(ticks, np.round(ticks))
            texts = legend_texts(ax.get_legend())  # each panel has its own legend
            for name in res:
                assert name.upper() in texts and f"paper {name.upper()}" in texts
            assert any("range over seeds" in t for t in texts)
            assert "paper's final level" in ax.get_legend().get_title().get_text()
        assert succ_ax.get_ylabel() == f"successes per cycle (of {TRIALS} trials)"
        assert steps_ax.get_ylabel().startswith("mean steps per trial")
        for name in res:
            paper_successes, paper_steps = PAPER_TABLE2[name]
            # the paper's successes per 5000 trials, scaled to the run's 500
            ref = labelled(succ_ax, f"paper {name.upper()}")
            np.testing.assert_allclose(ref.get_ydata(), paper_successes * TRIALS / 5000)
            assert ref.get_linestyle() == "--" and ref.get_color() == COLOURS[name]
            # steps per trial need no scaling: panel (b) is in the paper's Table 2 units
            ref = labelled(steps_ax, f"paper {name.upper()}")
            np.testing.assert_allclose(ref.get_ydata(), paper_steps)
            assert ref.get_linestyle() == "--" and ref.get_color() == COLOURS[name]
            mean = labelled(steps_ax, name.upper())
            np.testing.assert_array_equal(mean.get_xdata(), [1, 2, 3])
            np.testing.assert_allclose(mean.get_ydata(), [26.5, 22.5, 18.5])  # seed means
    finally:
        plt.close(fig)


def test_fig3_names_each_experiments_trials_when_they_differ():
    res = results(("ahc-pos",), trials=500) | results(("q-pos",), trials=5000)
    fig = draw_fig3(res)
    try:
        assert fig.axes[0].get_xlabel() == "training cycle (AHC-POS 500, Q-POS 5000 trials each)"
        np.testing.assert_allclose(labelled(fig.axes[0], "paper AHC-POS").get_ydata(), 472)
        np.testing.assert_allclose(labelled(fig.axes[0], "paper Q-POS").get_ydata(), 4650)
    finally:
        plt.close(fig)


def test_the_save_functions_write_the_built_figure_and_close_it(tmp_path, scene):
    t = np.linspace(-2, 2, 9)
    surface = {"theta1": t, "theta2": t, "V": np.add.outer(t, t)}
    before = plt.get_fignums()
    report.fig3_learning(tmp_path, results())
    report.fig4_value_surface(tmp_path, scene, {"ahc-tor": surface})
    assert plt.get_fignums() == before
    for name in ("fig3_learning.png", "fig4_value_surface.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig2_axes_in_metres_and_a_legend_for_every_mark(scene, untrained):
    agent, control = untrained
    starts = 2
    lanes = select_lanes(agent, np.zeros(starts, int))  # one lane per start
    fig = draw_fig2(scene, {"ahc-tor": (lanes, control)}, starts)
    try:
        (ax,) = fig.axes
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "y (m)")
        (legend,) = fig.legends
        handles = dict(zip(legend_texts(legend), legend.legend_handles, strict=True))
        assert handles["destination (within 0.05 m)"].get_color() == "gold"
        assert handles["start of a trial (end-effector)"].get_marker() == "o"
        assert handles["end-effector path: reached the goal"].get_linestyle() == "-"
        assert handles["end-effector path: did not reach it"].get_linestyle() == "--"
        _, outer = scene.arm.reach()
        assert handles[f"reach of the arm ({outer:.2f} m)"].get_linestyle() == ":"
        assert "obstacle" in handles and "arm links along the trial" in handles
        assert "one colour per start" in legend.get_title().get_text()
        circles = [p for p in ax.patches if isinstance(p, Circle)]
        (reach,) = [c for c in circles if c.get_linestyle() == ":"]
        assert reach.get_radius() == pytest.approx(outer)
        (goal,) = [c for c in circles if c.get_zorder() == 5]
        np.testing.assert_allclose(goal.center, scene.goal)
        # one end-effector path per start, solid exactly when the trial reached the goal
        paths = [
            ln
            for ln in ax.get_lines()
            if ln.get_linewidth() == 1.5 and ln.get_linestyle() != "None"
        ]
        assert len(paths) == starts
        solid = sum(ln.get_linestyle() == "-" for ln in paths)
        assert ax.get_title() == f"AHC-TOR: {solid}/{starts} reach the goal"
    finally:
        plt.close(fig)


def test_fig2_line_styles_follow_the_trial_outcome(scene, untrained, monkeypatch):
    agent, control = untrained
    outcomes = np.array([GOAL, TIMEOUT, GOAL])  # an untrained learner never reaches it
    real = report.rollouts

    def rollouts_ending(scene, agent, control, starts):
        paths, _ = real(scene, agent, control, starts)
        return paths, outcomes

    monkeypatch.setattr(report, "rollouts", rollouts_ending)
    lanes = select_lanes(agent, np.zeros(len(outcomes), int))
    fig = draw_fig2(scene, {"ahc-tor": (lanes, control)}, len(outcomes))
    try:
        (ax,) = fig.axes
        paths = [
            ln
            for ln in ax.get_lines()
            if ln.get_linewidth() == 1.5 and ln.get_linestyle() != "None"
        ]
        assert [ln.get_linestyle() for ln in paths] == ["-", "--", "-"]
        assert ax.get_title() == "AHC-TOR: 2/3 reach the goal"
    finally:
        plt.close(fig)


def test_fig4_colorbar_named_ik_solutions_and_the_papers_claim(scene):
    t1 = np.linspace(-3, 3, 31)
    t2 = np.linspace(-2.5, 2.5, 27)
    g1, g2 = np.meshgrid(t1, t2, indexing="ij")
    ik = ik_solutions(scene)
    v = sum(np.exp(-((g1 - a) ** 2 + (g2 - b) ** 2)) for a, b in ik)
    surfaces = {
        "ahc-pos": {"theta1": t1, "theta2": t2, "V": v},
        "ahc-tor": {"theta1": t1, "theta2": t2, "V": 0.5 * v},
    }
    names = [f"({j}) IK solution {j}: θ = ({a:.2f}, {b:.2f}) rad" for j, (a, b) in enumerate(ik, 1)]
    fig = draw_fig4(scene, surfaces)
    try:
        panels = [ax for ax in fig.axes if ax.name == "3d"]
        assert len(panels) == 2
        for ax, name in zip(panels, surfaces, strict=True):
            assert ax.get_title().startswith(name.upper())
            assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == (
                "θ1 (rad)",
                "θ2 (rad)",
                "V",
            )
            bar = ax.collections[0].colorbar  # the surface's colorbar
            assert bar is not None and bar.ax in fig.axes
            assert bar.ax.get_ylabel() == "V (learned evaluation)"
            v = surfaces[name]["V"]  # the colours span the surface's faces
            assert v.min() <= bar.vmin < bar.vmax <= v.max() and bar.vmax > 0.9 * v.max()
            for label, (a, b) in zip(names, ik, strict=True):  # both solutions, each panel
                xs, ys, _ = labelled(ax, label).get_data_3d()
                np.testing.assert_allclose([xs[0], ys[0]], [a, b])
        (legend,) = fig.legends  # one legend names the solutions of the panels' scene
        assert legend_texts(legend) == names
        assert "destination (0.55, 0.45) m" in legend.get_title().get_text()
        caption = " ".join(" ".join(t.get_text().split()) for t in fig.texts)
        assert "two solutions to the inverse kinematics" in caption
        assert "two peaks in the evaluation function surface as indicated by (1) and (2)" in (
            caption
        )
        assert "AHC-TOR" in caption
    finally:
        plt.close(fig)


def test_fig4_of_an_untrained_flat_surface(scene, untrained):
    agent, _ = untrained
    surf = value_surface(scene, agent, res=11)
    assert np.ptp(surf["V"]) == 0
    fig = draw_fig4(scene, {"ahc-tor": surf})
    try:
        assert fig.axes[0].collections[0].colorbar is not None
        assert len(fig.legends[0].get_texts()) == 2
    finally:
        plt.close(fig)


@pytest.mark.parametrize(
    ("trials", "cell", "header"),
    [
        (500, "(paper 472 of 500; 4720 of 5000)", "final successes of 500 trials"),
        (60, "(paper 56.6 of 60; 4720 of 5000)", "final successes of 60 trials"),
        (5000, "(paper 4720 of 5000)", "final successes of 5000 trials"),
    ],
)
def test_table2_scales_the_papers_successes_to_the_runs_trials(tmp_path, trials, cell, header):
    rows = table2_rows(results(("ahc-pos", "q-tor"), trials=trials))
    md = table2_markdown(rows, trials, 1000)
    scaled = "" if trials == 5000 else ", scaled from 5000"
    assert f"| {header} (paper's{scaled}) |" in md
    (ahc,) = [line for line in md.splitlines() if line.startswith("| AHC-POS |")]
    final = int(trials * (0.5 + 0.1 * 3)) + 1  # the last cycle's seed mean
    assert ahc.startswith(f"| AHC-POS | {final} ± 1 {cell} |")
    assert "(4720)" not in md  # nothing compares a run's count with the paper's bare 4720
    assert "| 17.99) |" not in md and "(17.99)" in md  # steps per trial are not scaled
    assert ("scaled by" in md) == (trials != 5000)
    write_table2(tmp_path, rows, trials, 1000)
    assert (tmp_path / "table2.md").read_text() == md
    with open(tmp_path / "table2.csv", newline="") as fh:
        written = {r["experiment"]: r for r in csv.DictReader(fh)}
    assert written["ahc-pos"]["paper_successes"] == "4720"  # the csv keeps the paper's figure
    assert written["q-tor"]["paper_successes"] == "4416"
