"""Tables and figures of the reproduction: Table 2 and Figures 2 to 4 of the paper.

Everything here reads what training produced (metric rows, learned agents) and
draws or tabulates it; nothing trains.
"""

from __future__ import annotations

import csv
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from armrl.envs.render import OBSTACLE, draw_scene  # noqa: E402
from armrl.model.plane import world_axes  # noqa: E402
from armrl.model.scene import Scene  # noqa: E402
from armrl.sim import GOAL, BatchSim, StartSampler, StepResult, sample_starts  # noqa: E402
from armrl.train.loop import step_loop  # noqa: E402

PAPER_TABLE2 = {  # final successes per 5000 trials, final average steps per trial
    "ahc-pos": (4720, 17.99),
    "ahc-tor": (4701, 12.72),
    "q-pos": (4650, 16.56),
    "q-tor": (4416, 15.41),
}
PAPER_TRIALS = 5000  # trials per cycle of the paper's training (and of its Table 2)
PAPER_MEMORY_K = {"ahc-pos": 672, "ahc-tor": 668, "q-pos": 2048, "q-tor": 2044}
COLOURS = {"ahc-pos": "tab:blue", "ahc-tor": "tab:red", "q-pos": "tab:green", "q-tor": "tab:orange"}
TABLE2_COLUMNS = (
    "experiment",
    "seeds",
    "cycles",
    "final_successes",
    "final_successes_std",
    "paper_successes",
    "final_steps",
    "final_steps_std",
    "paper_steps",
    "greedy_successes",
    "greedy_steps",
    "best_cycle",
    "trials_to_best",
    "memory_kib",
    "paper_memory_k",
)


def per_cycle(rows: list[dict], key: str) -> np.ndarray:
    """``(cycles, seeds)`` array of one metric from metric rows of one experiment."""
    cycles = sorted({int(r["cycle"]) for r in rows})
    seeds = sorted({int(r["seed"]) for r in rows})
    out = np.full((len(cycles), len(seeds)), np.nan)
    for r in rows:
        out[cycles.index(int(r["cycle"])), seeds.index(int(r["seed"]))] = float(r[key])
    return out


def best_level(successes: np.ndarray, trials: int, share: float = 0.98) -> tuple[int, int]:
    """The cycle (1-based) of the best seed-mean successes, and the trials per seed up to
    the first cycle that came within ``share`` of it (the trials "needed to reach its best
    level")."""
    mean = successes.mean(axis=1)
    best = int(np.argmax(mean))
    first = int(np.argmax(mean >= share * mean[best]))
    return best + 1, (first + 1) * trials


def table2_rows(results: dict[str, dict]) -> list[dict]:
    """One Table 2 row per experiment from ``{experiment: {"rows", "greedy", "memory",
    "trials"}}``."""
    out = []
    for name, res in results.items():
        succ = per_cycle(res["rows"], "successes")
        steps = per_cycle(res["rows"], "mean_steps")
        best_cycle, to_best = best_level(succ, res["trials"])
        paper_s, paper_t = PAPER_TABLE2[name]
        out.append(
            {
                "experiment": name,
                "seeds": succ.shape[1],
                "cycles": succ.shape[0],
                "final_successes": succ[-1].mean(),
                "final_successes_std": succ[-1].std(),
                "paper_successes": paper_s,
                "final_steps": steps[-1].mean(),
                "final_steps_std": steps[-1].std(),
                "paper_steps": paper_t,
                "greedy_successes": float(np.mean(res["greedy"]["successes"])),
                "greedy_steps": float(np.mean(res["greedy"]["mean_steps"])),
                "best_cycle": best_cycle,
                "trials_to_best": to_best,
                "memory_kib": res["memory"] / 1024,
                "paper_memory_k": PAPER_MEMORY_K[name],
            }
        )
    return out


def paper_successes(name: str, trials: int) -> float:
    """The paper's final successes of experiment ``name`` (Table 2, per 5000 trials)
    scaled to ``trials`` trials per cycle."""
    return PAPER_TABLE2[name][0] * trials / PAPER_TRIALS


def _paper_successes_text(name: str, trials: int) -> str:
    """``"paper 4720 of 5000"``, or scaled: ``"paper 472 of 500; 4720 of 5000"``."""
    paper = PAPER_TABLE2[name][0]
    if trials == PAPER_TRIALS:
        return f"paper {paper} of {PAPER_TRIALS}"
    scaled = paper_successes(name, trials)
    return f"paper {scaled:.{0 if scaled >= 100 else 1}f} of {trials}; {paper} of {PAPER_TRIALS}"


def table2_markdown(rows: list[dict], trials: int, greedy_trials: int) -> str:
    """Table 2 as markdown from :func:`table2_rows` (``trials`` per cycle).

    The paper's successes, given per 5000 trials, are scaled to ``trials`` so that each
    cell compares counts of the same number of trials.
    """
    lines = [
        f"| experiment | final successes of {trials} trials (paper's"
        + ("" if trials == PAPER_TRIALS else f", scaled from {PAPER_TRIALS}")
        + ") | final steps / trial (paper) "
        f"| greedy successes of {greedy_trials} trials | greedy steps / trial "
        "| trials per seed to best level | memory KiB (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['experiment'].upper()} | {r['final_successes']:.0f} ± "
            f"{r['final_successes_std']:.0f} ({_paper_successes_text(r['experiment'], trials)}) | "
            f"{r['final_steps']:.2f} ± {r['final_steps_std']:.2f} ({r['paper_steps']}) | "
            f"{r['greedy_successes']:.1f} | {r['greedy_steps']:.2f} | "
            f"{r['trials_to_best']} (cycle {r['trials_to_best'] // trials}; best: cycle "
            f"{r['best_cycle']} of {r['cycles']}) | "
            f"{r['memory_kib']:.0f} ({r['paper_memory_k']}K) |"
        )
    lines.append("")
    lines.append(
        f"Mean ± standard deviation over {rows[0]['seeds']} seeds, last cycle, counted "
        "during learning with exploration, as in the paper; greedy: the learned "
        "policy without exploration. Best level: the first cycle within 98 % of the "
        "best cycle's mean successes. The paper counts successes in cycles of "
        f"{PAPER_TRIALS} trials"
        + (
            "."
            if trials == PAPER_TRIALS
            else f"; this run's cycles have {trials}, so the paper's successes are scaled by "
            f"{trials}/{PAPER_TRIALS} (table2.csv keeps them per {PAPER_TRIALS})."
        )
    )
    return "\n".join(lines) + "\n"


def write_table2(out: Path, rows: list[dict], trials: int, greedy_trials: int) -> None:
    """Write ``table2.csv`` and ``table2.md`` (``trials`` per cycle).

    ``table2.csv`` keeps the paper's successes per 5000 trials (``paper_successes``);
    ``table2.md`` scales them to ``trials`` (:func:`table2_markdown`).
    """
    with open(out / "table2.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=TABLE2_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4g}" if isinstance(v, float) else v for k, v in row.items()})
    (out / "table2.md").write_text(table2_markdown(rows, trials, greedy_trials))


def _trials_per_cycle(results: dict[str, dict]) -> str:
    """``"500 trials"``, or each experiment's if they differ."""
    trials = {name: int(res["trials"]) for name, res in results.items()}
    if len(set(trials.values())) == 1:
        return f"{next(iter(trials.values()))} trials"
    return ", ".join(f"{name.upper()} {t}" for name, t in trials.items()) + " trials"


def draw_fig3(results: dict[str, dict]) -> Figure:
    """Figure 3: (a) successes per cycle, (b) mean steps per trial, the experiments together.

    Parameters
    ----------
    results
        ``{experiment: {"rows": metric rows, "trials": trials per cycle, ...}}`` as
        :func:`armrl.tools.reproduce.reproduce` collects them.

    Returns
    -------
    Figure
        Two panels, each with its own legend: per experiment the seed mean (line) and
        the seeds' range (band), and the paper's final level (Table 2) as a dashed line
        in the experiment's colour, its successes scaled to the run's trials per cycle.
        The paper's Figure 3(b) plots steps per cycle; panel (b) divides them by the
        (fixed) trials per cycle, which keeps the curve's shape and makes it comparable
        with Table 2's average steps per trial.
    """
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.6))
    panels = (("successes", 0), ("mean_steps", 1))
    for name, res in results.items():
        colour = COLOURS[name]
        paper = (paper_successes(name, int(res["trials"])), PAPER_TABLE2[name][1])
        for ax, (key, k) in zip(axes, panels, strict=True):
            values = per_cycle(res["rows"], key)
            cycles = np.arange(1, len(values) + 1)
            ax.plot(cycles, values.mean(axis=1), color=colour, label=name.upper(), marker=".")
            ax.fill_between(cycles, values.min(axis=1), values.max(axis=1), color=colour, alpha=0.2)
            ax.axhline(paper[k], color=colour, ls="--", lw=1.2, label=f"paper {name.upper()}")
    cycle_label = f"training cycle ({_trials_per_cycle(results)} each)"
    axes[0].set(
        xlabel=cycle_label,
        ylabel=f"successes per cycle (of {_trials_per_cycle(results)})",
        title="(a) performance improvement with training",
    )
    axes[1].set(
        xlabel=cycle_label,
        ylabel="mean steps per trial (= steps per cycle / trials)",
        title="(b) policy optimisation with training",
    )
    band = Patch(color="0.5", alpha=0.3, label="range over seeds (line: seed mean)")
    paper_note = "dashed: the paper's final level (Table 2)"
    for ax in axes:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        handles, labels = ax.get_legend_handles_labels()
        runs = [h for h, label in zip(handles, labels, strict=True) if "paper" not in label]
        papers = [h for h, label in zip(handles, labels, strict=True) if "paper" in label]
        # two columns: the runs and the band, then the paper's levels
        ax.legend(
            handles=[*runs, band, *papers],
            title=paper_note,
            fontsize=8,
            title_fontsize=8,
            ncol=2,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.14),
        )
    fig.tight_layout()
    return fig


def fig3_learning(out: Path, results: dict[str, dict]) -> None:
    """Save :func:`draw_fig3` as ``fig3_learning.png`` in ``out``."""
    _save(draw_fig3(results), out / "fig3_learning.png")


def _save(fig: Figure, path: Path) -> None:
    """Write ``fig`` as a PNG and close it."""
    try:
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)


def rollouts(
    scene: Scene, agent, control: str, starts: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """Greedy trajectories from ``starts``: per start the angles ``(steps + 1, n)``, and the
    event codes ``(K,)`` that ended them.

    One trial per lane of the reference loop :func:`armrl.train.loop.step_loop`, whose
    ``on_transition`` hook records the angles after each step.  ``agent`` must have one
    lane per start (see :func:`armrl.learn.agents.select_lanes`).
    """
    lanes = len(starts)
    sim = BatchSim(scene, lanes, control)
    sim.set_state(np.arange(lanes), starts)
    paths = [[q.copy()] for q in sim.q]
    events = np.zeros(lanes, dtype=int)

    def record(result: StepResult, stepped: np.ndarray) -> None:
        done = result.terminated | result.truncated
        for lane in np.flatnonzero(stepped):
            paths[lane].append((sim.end_q if done[lane] else sim.q)[lane].copy())
        events[stepped & done] = result.event[stepped & done]

    # one trial per lane (target 1): no lane is restarted, the sampler never draws
    sampler = StartSampler(sim, [np.random.default_rng(lane) for lane in range(lanes)])
    active, trials = np.ones(lanes, dtype=bool), np.zeros(lanes, dtype=np.int64)
    step_loop(sim, sampler, agent, active, trials, np.zeros((lanes, 7)), 1, greedy=True,
              on_transition=record)  # fmt: skip
    return [np.array(p) for p in paths], events


def fig2_legend(scene: Scene) -> list:
    """Proxy artists saying what Figure 2's marks mean."""
    _, outer = scene.arm.reach()
    tol = scene.config.goal.tolerance
    ink = "0.25"
    return [
        Line2D(
            [],
            [],
            ls="none",
            marker="o",
            ms=10,
            color="gold",
            label=f"destination (within {tol:g} m)",
        ),
        Line2D(
            [], [], ls="none", marker="o", ms=4, color=ink, label="start of a trial (end-effector)"
        ),
        Line2D([], [], ls="-", lw=1.5, color=ink, label="end-effector path: reached the goal"),
        Line2D([], [], ls="--", lw=1.5, color=ink, label="end-effector path: did not reach it"),
        Line2D([], [], ls="-", lw=2, alpha=0.35, color=ink, label="arm links along the trial"),
        Patch(color=OBSTACLE, label="obstacle"),
        Line2D([], [], ls=":", color="0.6", label=f"reach of the arm ({outer:.2f} m)"),
    ]


def draw_fig2(scene: Scene, runs: dict[str, tuple], starts: int = 5, seed: int = 7) -> Figure:
    """Figure 2: learned (greedy) trajectories from several starts, per experiment.

    Parameters
    ----------
    scene
        The scene the agents learned.
    runs
        Experiment names to ``(agent_with_one_lane_per_start, control)``.
    starts
        Start states (the same in every panel), one colour each.
    seed
        Draws the start states.

    Returns
    -------
    Figure
        One panel per experiment, axes in metres, and a legend below them.
    """
    probe = BatchSim(scene, 1)
    q0 = sample_starts(probe, np.random.default_rng(seed), starts)
    width = 4.2 * len(runs)
    fig, axes = plt.subplots(
        1, len(runs), figsize=(width, 4.6 if len(runs) > 1 else 5.4), squeeze=False
    )
    colours = plt.cm.viridis(np.linspace(0, 0.9, starts))
    for ax, (name, (agent, control)) in zip(axes[0], runs.items(), strict=True):
        draw_scene(ax, scene)
        paths, events = rollouts(scene, agent, control, q0)
        for path, event, colour in zip(paths, events, colours, strict=True):
            segs = scene.arm.segments(path)  # (steps, m, 2, 2)
            for k in range(0, len(path), max(1, len(path) // 6)):
                for seg in segs[k]:
                    ax.plot(seg[:, 0], seg[:, 1], color=colour, alpha=0.35, lw=2)
            ee = scene.arm.end_effector(path)
            ax.plot(ee[:, 0], ee[:, 1], color=colour, lw=1.5, ls="-" if event == GOAL else "--")
            ax.plot(*ee[0], "o", color=colour, ms=4)
        reached = int((events == GOAL).sum())
        ax.set_title(f"{name.upper()}: {reached}/{starts} reach the goal")
    legend = fig.legend(
        handles=fig2_legend(scene),
        loc="lower center",
        fontsize=8,
        ncol=4 if len(runs) > 1 else 2,
        title_fontsize=8,
        frameon=False,
        title="one colour per start position (the same starts in each panel)",
    )
    # the panels above the legend, however many rows it takes
    below = legend.get_window_extent(fig.canvas.get_renderer()).height / fig.bbox.height
    fig.tight_layout(rect=(0, below + 0.01, 1, 1))
    return fig


def fig2_trajectories(
    out: Path, scene: Scene, runs: dict[str, tuple], starts: int = 5, seed: int = 7
) -> None:
    """Save :func:`draw_fig2` as ``fig2_trajectories.png`` in ``out``."""
    _save(draw_fig2(scene, runs, starts, seed), out / "fig2_trajectories.png")


def ik_solutions(scene: Scene) -> np.ndarray:
    """Both inverse-kinematics solutions ``(2, 2)`` of a two-link arm's destination, in joint
    angles: solved for the links' angles in the plane, then turned into ``q`` by the links'
    directions at ``q = 0`` and the sign of each joint's axis along the plane's z (an arm
    hung in any plane, its links pointing anywhere at ``q = 0``)."""
    arm = scene.arm
    _, pos = arm.joint_frames(np.zeros(2))
    p0, p1, tip = pos[0, :2], pos[1, :2], arm.end_effector(np.zeros(2))
    l1, l2 = np.linalg.norm(p1 - p0), np.linalg.norm(tip - p1)
    a1 = np.arctan2(*(p1 - p0)[::-1])  # link 1's angle at q = 0
    a2 = np.arctan2(*(tip - p1)[::-1]) - a1  # link 2's, relative to link 1
    signs = np.sign(world_axes(arm.model)[:, 2])
    x, y = scene.goal - p0
    c2 = np.clip((x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    out = []
    for sign in (1.0, -1.0):
        t2 = sign * np.arccos(c2)
        t1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2))
        q = np.array([signs[0] * (t1 - a1), signs[1] * (t2 - a2)])
        out.append(np.arctan2(np.sin(q), np.cos(q)))  # in (-pi, pi]
    return np.array(out)


def value_surface(scene: Scene, agent, lane: int = 0, res: int = 61) -> dict[str, np.ndarray]:
    """The state value ``V(theta_1, theta_2)`` of one lane at zero joint velocities on a
    grid (Figure 4: the AHC critic)."""
    arm = scene.arm
    t1 = np.linspace(arm.lower[0], arm.upper[0], res)
    t2 = np.linspace(arm.lower[1], arm.upper[1], res)
    g1, g2 = np.meshgrid(t1, t2, indexing="ij")
    obs = np.zeros((res * res, 4))
    obs[:, 0], obs[:, 2] = g1.ravel(), g2.ravel()
    v = agent.lane_values(obs, lane)
    return {"theta1": t1, "theta2": t2, "V": v.reshape(res, res)}


def peaks(v: np.ndarray, count: int = 2, radius: int = 5) -> np.ndarray:
    """Grid indices ``(<= count, 2)`` of the highest peaks of a surface, highest first.

    A peak is a cell no lower than any cell within ``radius`` cells of it (so the
    small ridges the tilings leave on a hillside do not count); of a flat top only
    its first cell is kept.
    """
    pad = np.pad(v, radius, constant_values=-np.inf)
    around = np.full(v.shape, -np.inf)
    for a in range(-radius, radius + 1):
        for b in range(-radius, radius + 1):
            if (a or b) and a * a + b * b <= radius * radius:
                window = pad[
                    radius + a : radius + a + v.shape[0], radius + b : radius + b + v.shape[1]
                ]
                around = np.maximum(around, window)
    flat = np.flatnonzero(v >= around)
    chosen: list[np.ndarray] = []
    for cell in flat[np.argsort(v.ravel()[flat], kind="stable")[::-1]]:
        ij = np.array(np.unravel_index(cell, v.shape))
        if all(np.sum((ij - c) ** 2) > radius * radius for c in chosen):
            chosen.append(ij)
        if len(chosen) == count:
            break
    return np.array(chosen).reshape(-1, 2)


FIG4_CAPTION = (
    "Tham & Prager (1993, section 4) on their Figure 4, the evaluation function learnt by "
    "AHC-TOR (“the AHC-POS evaluation function had the same shape”): “There are two "
    "possible robot configurations in which the end-effector reaches the destination, "
    "i.e. two solutions to the inverse kinematics. These correspond to two peaks in the "
    "evaluation function surface as indicated by (1) and (2) in the graph.”  "
    "Here: this run's learned V at zero joint velocities; the vertical lines (1) and (2) "
    "stand at the two inverse-kinematics solutions of this scene's destination."
)
IK_COLOURS = ("red", "magenta")


def draw_fig4(scene: Scene, surfaces: dict[str, dict]) -> Figure:
    """Figure 4: the critic's surfaces with the two IK solutions marked (1) and (2).

    Parameters
    ----------
    scene
        The scene (a two-link arm) whose destination the solutions reach.
    surfaces
        Experiment names to :func:`value_surface` results.

    Returns
    -------
    Figure
        One 3-D panel per surface with a colorbar of V, a legend naming the two
        solutions' angles and the paper's claim about them as the caption.
    """
    ik = ik_solutions(scene)
    fig = plt.figure(figsize=(6.4 * len(surfaces), 6.4))
    for k, (name, surf) in enumerate(surfaces.items(), start=1):
        ax = fig.add_subplot(1, len(surfaces), k, projection="3d")
        g1, g2 = np.meshgrid(surf["theta1"], surf["theta2"], indexing="ij")
        v = surf["V"]
        mesh = ax.plot_surface(g1, g2, v, cmap="viridis", linewidth=0, antialiased=True)
        fig.colorbar(mesh, ax=ax, shrink=0.5, pad=0.08, label="V (learned evaluation)")
        low, top = float(v.min()), float(v.max())
        above = top + 0.08 * (top - low or 1.0)
        for j, ((a, b), colour) in enumerate(zip(ik, IK_COLOURS, strict=True), start=1):
            ax.plot(
                [a, a],
                [b, b],
                [low, top],
                color=colour,
                lw=2,
                label=f"({j}) IK solution {j}: θ = ({a:.2f}, {b:.2f}) rad",
            )
            ax.text(a, b, above, f"({j})", color=colour)
        ax.set(
            xlabel="θ1 (rad)",
            ylabel="θ2 (rad)",
            zlabel="V",
            title=f"{name.upper()}: V at θ̇1 = θ̇2 = 0 rad/s",
        )
    caption = fig.text(
        0.5,
        0.01,
        textwrap.fill(FIG4_CAPTION, 100 + 40 * (len(surfaces) - 1)),
        ha="center",
        va="bottom",
        fontsize=8.5,
    )
    renderer = fig.canvas.get_renderer()
    below = caption.get_window_extent(renderer).height / fig.bbox.height + 0.02
    # the same scene in every panel: one legend names both solutions
    legend = fig.legend(
        handles=ax.get_legend_handles_labels()[0],
        loc="lower center",
        bbox_to_anchor=(0.5, below),
        ncol=2,
        fontsize=9,
        title=f"the destination ({scene.goal[0]:g}, {scene.goal[1]:g}) m is reached at",
        title_fontsize=9,
    )
    below += legend.get_window_extent(renderer).height / fig.bbox.height
    fig.tight_layout(rect=(0, below, 1, 0.95))  # tight_layout would cut 3-D axes' titles
    return fig


def fig4_value_surface(out: Path, scene: Scene, surfaces: dict[str, dict]) -> None:
    """Save :func:`draw_fig4` as ``fig4_value_surface.png`` in ``out``."""
    _save(draw_fig4(scene, surfaces), out / "fig4_value_surface.png")
