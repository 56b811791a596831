"""``armrl reproduce --links``: the reproduction on arms of two to five links (issue 15).

For each arm, :func:`armrl.tools.reproduce.reproduce` runs the experiments on the arm's
packaged scene into ``OUT/<n>-link`` (Table 2, Figures 2 and 3, the metrics and the runs,
as for the paper's arm); then :func:`armrl.tools.planner.reference` plans and executes
paths from the starts of lane 0's greedy evaluation, the planner-guided reference for the
steps per trial.  At the top of ``OUT``:

``links.csv``, ``links.md``
    One row per arm and experiment: training trials, the last cycle's successes (with
    exploration), the greedy successes (mean, lowest and highest seed), the greedy steps
    per trial beside the planner's and their ratio, the trials to the best level and the
    memory per agent; ``links.md`` also states the budget, the seeds, the wall time of
    each arm and the planner's settings.
``links_learning.png``
    Successes per cycle against training trials: one panel per arm, one line per
    experiment (seed mean) with the range over the seeds.

They are rewritten after each arm, so that a long run shows the arms done so far.

Budgets, in cycles per experiment (:data:`ARMS`): the two-link arm keeps the paper scene's
own rules of :data:`armrl.tools.reproduce.BUDGETS`; the others train a fixed number of
cycles.  ``cycles`` overrides every arm's.

The command line's parser reads :data:`ARMS` for its help, so the modules that train and
draw are imported inside the functions that use them.
"""

from __future__ import annotations

import csv
import inspect
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from armrl.errors import ConfigError
from armrl.model.data import data_path
from armrl.train.presets import EXPERIMENTS

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class LinkArm:
    """One arm: its packaged scene, and the cycles each experiment trains under each
    budget (``None``: that budget's rule in :data:`armrl.tools.reproduce.BUDGETS`)."""

    scene: str
    quick: int | None
    paper: int | None

    def cycles(self, budget: str) -> int | None:
        """The cycles per experiment under ``budget`` (``"quick"`` or ``"paper"``)."""
        return {"quick": self.quick, "paper": self.paper}[budget]


ARMS = {
    2: LinkArm("paper", quick=None, paper=None),  # 4 cycles; 10 to 60, to its best level
    3: LinkArm("three_link", quick=2, paper=20),
    4: LinkArm("four_link", quick=2, paper=60),
    5: LinkArm("five_link", quick=2, paper=20),  # "as few as you can" (issue 15): 100,000
}
PAPER_SCENE = "paper"  # run as reproduce's default scene, recorded as a plain reproduction's
OUTPUTS = ("links.csv", "links.md", "links_learning.png")
COLUMNS = (
    "links",
    "scene",
    "experiment",
    "seeds",
    "cycles",
    "trials_per_cycle",
    "training_trials",
    "final_successes",
    "final_successes_std",
    "greedy_trials",
    "greedy_successes",
    "greedy_successes_std",
    "greedy_successes_min",
    "greedy_successes_max",
    "greedy_successes_seeds",
    "greedy_steps",
    "planner_starts",
    "planner_successes",
    "planner_steps",
    "steps_ratio",
    "best_cycle",
    "trials_to_best",
    "memory_kib",
    "table_fill",
)


def part(links: int) -> str:
    """The subfolder of an arm's reproduction: ``"3-link"``."""
    return f"{links}-link"


def budget_help() -> str:
    """The arms and their budgets in a sentence, for ``--help``."""

    def cycles(arm: LinkArm) -> str:
        if arm.quick is None and arm.paper is None:
            return "the budgets above"
        return f"quick {arm.quick}, paper {arm.paper} cycles"

    return "; ".join(f"{n} ({arm.scene}): {cycles(arm)}" for n, arm in ARMS.items())


def check_links(links) -> tuple[int, ...]:
    """``links`` as a tuple of arms of :data:`ARMS`, each once.

    Raises
    ------
    armrl.ConfigError
        For an empty list, an arm not in :data:`ARMS` or one named twice.
    """
    links = tuple(links)
    unknown = [n for n in links if n not in ARMS]
    twice = sorted({n for n in links if links.count(n) > 1})
    if not links or unknown or twice:
        what = f"unknown {unknown}" if unknown else f"named twice {twice}" if twice else "none"
        raise ConfigError(f"links: {what}; choose among {list(ARMS)}, each once")
    return links


def scene_path(links: int) -> str | None:
    """The scene file of an arm (``None`` for the paper's: reproduce's default)."""
    name = ARMS[links].scene
    return None if name == PAPER_SCENE else str(data_path("scenes", f"{name}.toml"))


def arm_rows(links: int, result: dict, planner: dict, greedy_trials: int) -> list[dict]:
    """The rows of one arm from :func:`armrl.tools.reproduce.reproduce`'s result (its Table 2
    rows and greedy evaluations) and the planner's :meth:`PlannerResult.summary`."""
    rows = []
    for row in result["table2"]:
        name = row["experiment"]
        greedy = np.asarray(result["results"][name]["greedy"]["successes"], dtype=float)
        trials = int(result["results"][name]["trials"])
        ref = float(planner["mean_steps"])
        rows.append(
            {
                "links": links,
                "scene": ARMS[links].scene,
                "experiment": name,
                "seeds": row["seeds"],
                "cycles": row["cycles"],
                "trials_per_cycle": trials,
                "training_trials": row["cycles"] * trials,
                "final_successes": float(row["final_successes"]),
                "final_successes_std": float(row["final_successes_std"]),
                "greedy_trials": greedy_trials,
                "greedy_successes": row["greedy_successes"],
                "greedy_successes_std": float(greedy.std()),
                "greedy_successes_min": float(greedy.min()),
                "greedy_successes_max": float(greedy.max()),
                "greedy_successes_seeds": ";".join(f"{v:.0f}" for v in greedy),
                "greedy_steps": row["greedy_steps"],
                "planner_starts": int(planner["starts"]),
                "planner_successes": int(planner["successes"]),
                "planner_steps": ref,
                "steps_ratio": row["greedy_steps"] / ref if ref > 0 else math.nan,
                "best_cycle": row["best_cycle"],
                "trials_to_best": row["trials_to_best"],
                "memory_kib": float(row["memory_kib"]),
                "table_fill": float(np.mean(result["results"][name]["fill"])),
            }
        )
    return rows


def memory_text(kib: float) -> str:
    """``"276 KiB"`` or ``"1.2 MiB"``."""
    return f"{kib:.0f} KiB" if kib < 1024 else f"{kib / 1024:.1f} MiB"


def duration(seconds: float) -> str:
    """``"42 s"``, ``"12 min 05 s"`` or ``"3 h 07 min"``."""
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _rule_text(budget: str, arm: LinkArm, cycles: int | None) -> str:
    """The cycles an arm's experiments train, in words."""
    from armrl.tools.reproduce import BUDGETS

    if cycles is not None:
        return f"{cycles} (--cycles)"
    if arm.cycles(budget) is not None:
        return f"{arm.cycles(budget)}"
    rule = BUDGETS[budget]
    if rule.min_cycles == rule.max_cycles:
        return f"{rule.min_cycles}"
    return (
        f"{rule.min_cycles} to {rule.max_cycles}: until {rule.patience} cycles pass without "
        "a better one"
    )


def links_markdown(arms: dict[int, dict], settings: dict) -> str:
    """``links.md`` from the arms done (``{links: {"rows", "planner", "wall_seconds",
    "rule"}}``) and the run's ``settings`` (budget, trials, greedy_trials, seed)."""
    from armrl.tools.report import best_level

    share = inspect.signature(best_level).parameters["share"].default  # Table 2's rule
    trials, greedy = settings["trials"], settings["greedy_trials"]
    lines = [
        f"# armrl reproduce --links: arms of {', '.join(map(str, arms))} links",
        "",
        f"Budget `{settings['budget']}`, cycles of {trials} trials; "
        f"{settings['seeds']} seeds per experiment; machine: {platform.machine()}, "
        f"{os.cpu_count()} CPUs.",
        "",
        f"| links | experiment | training trials per seed | final successes / {trials} "
        f"(exploring) | greedy successes / {greedy}: mean (lowest-highest seed) "
        "| greedy steps / trial | planner steps / trial (reached) | greedy / planner steps "
        "| trials per seed to best level | memory per agent (tables filled) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for arm in arms.values():
        for r in arm["rows"]:
            lines.append(
                f"| {r['links']} | {r['experiment'].upper()} | {r['training_trials']:,} | "
                f"{r['final_successes']:.0f} ± {r['final_successes_std']:.0f} | "
                f"{r['greedy_successes']:.1f} ({r['greedy_successes_min']:.0f}-"
                f"{r['greedy_successes_max']:.0f}) | {r['greedy_steps']:.2f} | "
                f"{r['planner_steps']:.2f} ({r['planner_successes']}/{r['planner_starts']}) | "
                f"{r['steps_ratio']:.2f} | {r['trials_to_best']:,} (best: cycle {r['best_cycle']} "
                f"of {r['cycles']}) | {memory_text(r['memory_kib'])} "
                f"({100 * r['table_fill']:.0f} %) |"
            )
    lines += [
        "",
        "| links | scene | cycles per experiment | training wall time (its runs) | planner: "
        "starts, planned, reached, mean (median) steps | planner's time | planner settings |",
        "|---|---|---|---|---|---|---|",
    ]
    keys = ("max_delta", "samples", "goals", "k", "resolution", "clearance", "lookahead")
    for n, arm in arms.items():
        p = arm["planner"]
        lines.append(
            f"| {n} | {ARMS[n].scene} | {arm['rule']} | {duration(arm['wall_seconds'])} | "
            f"{p['starts']}, {p['planned']}, {p['successes']}, {p['mean_steps']:.2f} "
            f"({p['median_steps']:.1f}) | {duration(p['seconds_plan'] + p['seconds_execute'])} | "
            + ", ".join(f"{k} {p[k]:g}" for k in keys)
            + f", rng_seed {p['rng_seed']} |"
        )
    lines += [
        "",
        f"Final: the last cycle, counted during learning with exploration; mean ± standard "
        f"deviation over the seeds. Greedy: each seed's policy without exploration over "
        f"{greedy} trials (armrl.train.trainer.evaluate, seed {settings['seed']}, lane k "
        "for seed k); the mean over the seeds, and the lowest and highest seed "
        "(links.csv lists every seed). Greedy steps per trial count every trial, those "
        "that failed too.",
        "",
        f"Planner: the first {settings['planner_starts']} starts of lane 0's greedy "
        "evaluation (those the first seed's policy met), joint-space paths planned on a "
        "roadmap, shortened, and followed through the scene's PD controller with position "
        "commands of at most max_delta rad per joint and step "
        "(armrl.tools.planner.reference); its steps are the mean over the trials that reached"
        " the goal. Greedy / planner: the greedy steps per trial over the planner's.",
        "",
        f"Best level: the first cycle within {share:.0%} of the best cycle's seed-mean "
        "successes (as in table2.md); trials per seed up to the end of that cycle. "
        "Memory: one agent's weights and eligibility queue. Each arm's Table 2, Figures 2 "
        "and 3, metrics and runs are in its folder N-link/.",
    ]
    return "\n".join(lines) + "\n"


def write_links_csv(path: Path, rows: list[dict]) -> None:
    """Write the rows as ``links.csv`` (floats to 6 significant digits)."""
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})


def draw_learning(arms: dict[int, dict]) -> Figure:
    """Successes per cycle against training trials per seed: one panel per arm, one line
    per experiment (the seed mean) and its band (the range over the seeds).

    ``arms``: ``{links: {"result": reproduce's result, ...}}``.
    """
    from matplotlib.figure import Figure  # no pyplot: a figure of its own, drawn by Agg
    from matplotlib.patches import Patch

    from armrl.tools.report import COLOURS, per_cycle

    cols = len(arms) if len(arms) <= 3 else 2
    rows = math.ceil(len(arms) / cols)
    fig = Figure(figsize=(5.2 * cols, 4.2 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel()[len(arms) :]:
        ax.set_visible(False)
    for ax, (n, arm) in zip(axes.ravel(), arms.items(), strict=False):
        trials_seen = set()
        for name, res in arm["result"]["results"].items():
            trials = int(res["trials"])
            trials_seen.add(trials)
            succ = per_cycle(res["rows"], "successes")
            x = np.arange(1, len(succ) + 1) * trials
            colour = COLOURS[name]
            ax.plot(x, succ.mean(axis=1), color=colour, marker=".", label=name.upper())
            ax.fill_between(x, succ.min(axis=1), succ.max(axis=1), color=colour, alpha=0.2)
        seeds = arm["rows"][0]["seeds"]
        ax.set(
            title=f"{n} links ({ARMS[n].scene}), {seeds} seeds",
            xlabel="training trials per seed",
            ylabel=f"successes per cycle of {'/'.join(map(str, sorted(trials_seen)))} trials",
        )
        ax.set_xlim(left=0)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
        ax.grid(alpha=0.3)
    handles, labels = [], []
    for ax in axes.ravel()[: len(arms)]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(h)
                labels.append(label)
    handles.append(Patch(color="0.5", alpha=0.3, label="range over seeds (line: seed mean)"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle("Successes during training (with exploration) against trials, per arm")
    fig.tight_layout(rect=(0, 0.06, 1, 0.96))
    return fig


def write_links(out: Path, arms: dict[int, dict], settings: dict) -> list[dict]:
    """Write ``links.csv``, ``links.md`` and ``links_learning.png`` of the arms done into
    ``out``; return the rows."""
    rows = [row for arm in arms.values() for row in arm["rows"]]
    write_links_csv(out / "links.csv", rows)
    (out / "links.md").write_text(links_markdown(arms, settings))
    draw_learning(arms).savefig(out / "links_learning.png", dpi=120)
    return rows


def reproduce_links(
    out: Path,
    links: tuple[int, ...] = tuple(ARMS),
    budget: str = "quick",
    cycles: int | None = None,
    seeds: int | None = None,
    trials: int = 5000,
    experiments: tuple[str, ...] = EXPERIMENTS,
    greedy_trials: int = 1000,
    table1: bool = False,
    package_dirs: tuple[str, ...] = (),
    force: bool = False,
    log: Callable[[str], None] = print,
    resume: bool = False,
    planner_starts: int = 1000,
    planner_options: dict | None = None,
) -> dict:
    """Reproduce on each arm of ``links`` and write the comparison into ``out``.

    Parameters
    ----------
    out
        Output directory: each arm's reproduction in ``out/<n>-link``, and :data:`OUTPUTS`.
    links
        Arms by their number of links, keys of :data:`ARMS`.
    budget
        ``"quick"`` or ``"paper"``: the cycles per arm of :data:`ARMS`.
    cycles, seeds
        Override every arm's cycles and seeds (the budget's 4).
    trials, experiments, greedy_trials, table1, package_dirs
        As :func:`armrl.tools.reproduce.reproduce`'s, for every arm.
    force
        Overwrite an earlier ``--links`` reproduction in ``out``.
    resume
        Keep an earlier one and take the runs it finished with the same configuration and
        budget (:func:`armrl.tools.reproduce.finished_run`); train the others.
    log
        Receives reproduce's lines, each with its arm, and one per arm's planner.
    planner_starts, planner_options
        The planner's starts (the first of lane 0's greedy evaluation) and further
        arguments of :func:`armrl.tools.planner.reference` (``samples``, ``rng_seed`` ...).

    Returns
    -------
    dict
        ``{"arms": {links: {"result", "planner", "rows", "wall_seconds", "rule"}},
        "rows": every row, "wall_seconds": ...}``.

    Raises
    ------
    armrl.ConfigError
        For bad arms, budget, counts, experiments or planner options, or an ``out`` that
        :func:`armrl.tools.reproduce.prepare_out` refuses: all before any training.
    """
    from armrl.tools.planner import reference
    from armrl.tools.reproduce import BUDGETS, configure, prepare_out, reproduce
    from armrl.train.trainer import evaluate

    links = check_links(links)
    if budget not in BUDGETS:
        raise ConfigError(f"budget: must be one of {list(BUDGETS)}, got {budget!r}")
    for key, value in (("seeds", seeds), ("planner_starts", planner_starts)):
        if value is not None and value < 1:
            raise ConfigError(f"{key}: must be >= 1, got {value}")
    seed = inspect.signature(evaluate).parameters["seed"].default  # the greedy starts
    options = dict(planner_options or {})
    scenes = {}
    for n in links:
        arm_cycles = cycles if cycles is not None else ARMS[n].cycles(budget)
        _, _, scene = configure(
            budget, arm_cycles, seeds, trials, scene_path(n), package_dirs, experiments,
            greedy_trials, table1,
        )  # fmt: skip
        if scene.arm.n_joints != n:
            raise ConfigError(f"links: scene {ARMS[n].scene} has {scene.arm.n_joints} joints")
        try:
            inspect.signature(reference).bind(scene, planner_starts, seed, 0, **options)
        except TypeError as exc:
            raise ConfigError(f"planner options: {exc}") from None
        scenes[n] = scene
    prepare_out(out, force, files=OUTPUTS, parts=tuple(part(n) for n in ARMS), resume=resume)
    out.mkdir(parents=True, exist_ok=True)
    settings = {
        "budget": budget,
        "trials": trials,
        "greedy_trials": greedy_trials,
        "seed": seed,
        "seeds": seeds or BUDGETS[budget].seeds,
        "planner_starts": planner_starts,
    }
    started = time.perf_counter()
    arms: dict[int, dict] = {}
    rows: list[dict] = []
    for n in links:
        arm_cycles = cycles if cycles is not None else ARMS[n].cycles(budget)
        log(f"armrl reproduce --links: {n} links ({ARMS[n].scene}) -> {out / part(n)}")
        result = reproduce(
            out / part(n),
            budget=budget,
            cycles=arm_cycles,
            seeds=seeds,
            trials=trials,
            scene_path=scene_path(n),
            package_dirs=package_dirs,
            experiments=experiments,
            greedy_trials=greedy_trials,
            table1=table1,
            log=lambda line, n=n: log(f"[{n} links] {line}"),
            resume=resume,
        )
        planner = reference(scenes[n], starts=planner_starts, seed=seed, lane=0, **options)
        summary = planner.summary()
        log(
            f"[{n} links] planner: {summary['successes']}/{summary['starts']} reach the goal, "
            f"{summary['mean_steps']:.2f} steps per trial"
        )
        arms[n] = {
            "result": result,
            "planner": summary,
            "rows": arm_rows(n, result, summary, greedy_trials),
            "wall_seconds": sum(res["seconds"] for res in result["results"].values()),
            "rule": _rule_text(budget, ARMS[n], cycles),
        }
        rows = write_links(out, arms, settings)  # after each arm: the arms done so far
    wall = time.perf_counter() - started
    log(f"armrl reproduce --links done in {wall:.1f} s; wrote {out}")
    return {"arms": arms, "rows": rows, "wall_seconds": wall}
