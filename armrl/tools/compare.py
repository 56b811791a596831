"""``armrl compare``: runs of ``armrl train`` and ``armrl baseline`` side by side.

For each run: successes per 1000 trials and steps per trial (training, with exploration)
against env steps and against wall time per seed, in one figure, and a table of the last
row, the greedy evaluation (optional, :func:`armrl.train.trainer.evaluate` or
:func:`armrl.tools.baseline.evaluate_baseline`) and the rates, and a table of how soon each
run's training rows first reached 850 and 990 successes per 1000, in env steps and in
wall time (:func:`speed_table`).

Env steps are control steps of the task, whoever takes them.  Wall time is per seed: a
baseline trains its seeds one after another, so a seed's is its own; a CMAC run trains
its seeds as lanes of one process on one core, so a seed's share is the run's wall time
over its seeds, spread over its rows in proportion to their steps (the rate of a CMAC run
is steady; its ``summary.json`` gives only the whole).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from armrl.tools.baseline import evaluate_baseline, finished_seeds, is_baseline, read_baseline
from armrl.train.runs import load_run, read_config, read_metrics
from armrl.train.trainer import evaluate


def curves(run: Path) -> dict:
    """``name``, and per seed arrays ``env_steps``, ``wall``, ``successes`` (per 1000
    trials of each row) and ``mean_steps``, of one run directory (of a baseline, its
    seeds that finished training)."""
    rows = read_metrics(run)
    summary = json.loads((run / "summary.json").read_text())
    baseline = is_baseline(run)
    name = read_baseline(run).label if baseline else read_config(run).experiment
    seeds: dict[int, dict[str, np.ndarray]] = {}
    ran = finished_seeds(run) if baseline else sorted({int(r["seed"]) for r in rows})
    for seed in ran:
        mine = [r for r in rows if int(r["seed"]) == seed]
        steps = np.cumsum([r["steps"] for r in mine], dtype=float)
        if baseline:
            env_steps = np.array([r["env_steps"] for r in mine], dtype=float)
            wall = np.array([r["wall_seconds"] for r in mine], dtype=float)
        else:
            env_steps = steps
            share = summary["wall_seconds"] / len(summary["seeds"])
            wall = share * steps / (summary["total_steps"] / len(summary["seeds"]))
        seeds[seed] = {
            "env_steps": env_steps,
            "wall": wall,
            "successes": np.array([1000 * r["successes"] / r["trials"] for r in mine]),
            "mean_steps": np.array([r["mean_steps"] for r in mine]),
        }
    return {"name": name, "baseline": baseline, "seeds": seeds, "run": str(run)}


def greedy(run: Path, trials: int = 1000) -> dict[str, np.ndarray]:
    """The greedy evaluation of a run's learners: per-seed ``successes`` and
    ``mean_steps``."""
    if is_baseline(run):
        return evaluate_baseline(run, trials, greedy=True)
    config, scene, agent = load_run(run)
    return evaluate(scene, agent, config.control, trials, greedy=True)


def table(runs: list[dict], evaluations: dict[str, dict] | None = None) -> str:
    """A markdown table: per run its last row's training successes and steps (mean over
    seeds, lowest-highest seed), env steps and wall time per seed, env steps per second,
    and the greedy evaluation where given."""
    head = ("| run | seeds | env steps per seed | successes per 1000 (training, last row) "
            "| steps per trial | wall time per seed | env steps/s per seed | greedy successes "
            "| greedy steps |")  # fmt: skip
    lines = [head, "|" + "---|" * 9]
    for c in runs:
        last = [s for s in c["seeds"].values() if len(s["successes"])]
        succ = np.array([s["successes"][-1] for s in last])
        steps = np.mean([s["env_steps"][-1] for s in last])
        wall = np.mean([s["wall"][-1] for s in last])
        g = (evaluations or {}).get(c["run"])
        greedy_cells = "– | –"
        if g is not None:
            gs = g["successes"]
            greedy_cells = (
                f"{gs.mean():.1f} ({gs.min():.0f}–{gs.max():.0f}) | {g['mean_steps'].mean():.2f}"
            )
        lines.append(
            f"| {c['name']} | {len(last)} | {steps:,.0f} | {succ.mean():.1f} "
            f"({succ.min():.0f}–{succ.max():.0f}) | "
            f"{np.mean([s['mean_steps'][-1] for s in last]):.2f} | {seconds(wall)} s | "
            f"{steps / wall:,.0f} | {greedy_cells} |"
        )
    return "\n".join(lines)


THRESHOLDS = (850, 990)  # successes per 1000: the rows speed_table reports the first of


def first_reach(seed: dict[str, np.ndarray], threshold: float) -> tuple[float, float] | None:
    """The env steps and wall time at which a seed's first training row of at least
    ``threshold`` successes per 1000 ended, or None if no row reached it."""
    hits = np.flatnonzero(seed["successes"] >= threshold)
    if not len(hits):
        return None
    return float(seed["env_steps"][hits[0]]), float(seed["wall"][hits[0]])


def speed_table(runs: list[dict], thresholds: tuple[int, ...] = THRESHOLDS) -> str:
    """A markdown table of how soon each run learned: for each threshold, the env steps
    and the wall time per seed at which each seed's first training row reached it
    (lowest-highest seed; the seeds whose rows never did are counted).  A row holds as
    many trials as its run's ``trials``, so runs of smaller rows reach a threshold by
    chance more readily."""
    cells = " | ".join(f"env steps to {t} | wall time to {t}" for t in thresholds)
    lines = [f"| run | seeds | {cells} |", "|" + "---|" * (2 + 2 * len(thresholds))]
    for c in runs:
        seeds = [s for s in c["seeds"].values() if len(s["successes"])]
        row = [c["name"], str(len(seeds))]
        for t in thresholds:
            reached = [r for r in (first_reach(s, t) for s in seeds) if r is not None]
            never = f" ({len(seeds) - len(reached)} never)" if len(reached) < len(seeds) else ""
            if not reached:
                row += ["never", "never"]
                continue
            steps, wall = np.array(reached).T
            row += [_span(steps, "{:,.0f}".format) + never, _span(wall, seconds) + " s"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def seconds(value: float) -> str:
    """Seconds to three significant figures, in whole seconds from 1000 on (``0.648``,
    ``224``, ``4,460``), never in scientific notation."""
    if value >= 999.5:
        return f"{value:,.0f}"
    return np.format_float_positional(float(f"{value:.3g}"), trim="-")


def _span(values: np.ndarray, text) -> str:
    """``lowest–highest`` of ``values`` written by ``text``, or the one value."""
    low, high = text(values.min()), text(values.max())
    return low if low == high else f"{low}–{high}"


def on_grid(seeds: list[dict], xkey: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The seeds' ``key`` against their ``xkey`` on common points: ``x`` ``(n,)`` over the
    range every seed's rows cover (``n`` the most rows of a seed; evenly spaced, or evenly
    on a log scale for ``wall``) and ``y`` ``(seeds, n)``, each seed's rows interpolated
    linearly.  A single seed keeps its own rows."""
    if len(seeds) == 1:
        return seeds[0][xkey], seeds[0][key][None]
    lo = max(s[xkey][0] for s in seeds)
    hi = min(s[xkey][-1] for s in seeds)
    n = max(len(s[xkey]) for s in seeds)
    spaced = np.geomspace if xkey == "wall" and lo > 0 else np.linspace
    x = spaced(lo, hi, n) if hi > lo else np.array([hi])
    return x, np.array([np.interp(x, s[xkey], s[key]) for s in seeds])


def figure(runs: list[dict], path: Path, title: str = "") -> None:
    """Successes per 1000 trials (top) and steps per trial (bottom), in training, against
    env steps (left) and wall time per seed (right, logarithmic): each run's mean over its
    seeds on common points (:func:`on_grid`), the range of its seeds shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex="col", sharey="row")
    for c in runs:
        seeds = [s for s in c["seeds"].values() if len(s["successes"])]
        style = "--" if c["baseline"] else "-"
        for row, key in enumerate(("successes", "mean_steps")):
            for col, xkey in enumerate(("env_steps", "wall")):
                ax = axes[row, col]
                x, y = on_grid(seeds, xkey, key)
                (line,) = ax.plot(x, y.mean(axis=0), style, marker="o", ms=3, label=c["name"])
                ax.fill_between(x, y.min(axis=0), y.max(axis=0), alpha=0.15,
                                color=line.get_color())  # fmt: skip
    axes[1, 0].set_xlabel("env steps per seed")
    axes[1, 1].set_xlabel("wall time per seed (s, one core)")
    axes[0, 1].set_xscale("log")
    axes[0, 0].set_ylabel("successes per 1000 trials (training)")
    axes[1, 0].set_ylabel("steps per trial (training)")
    axes[0, 0].set_ylim(0, 1000)
    axes[1, 0].set_ylim(bottom=0)
    axes[0, 0].legend(fontsize=8, loc="lower right")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
