"""``armrl reproduce``: the four experiments, Table 2 and Figures 2 to 4.

Each experiment trains ``seeds`` independent learners as lanes of one batch,
in cycles of 5000 trials, counting successes during learning (with
exploration) as the paper does; then the learned policies are evaluated
greedily.  Budgets:

``quick``
    4 cycles per experiment: about 15 s of wall time on a 2-core machine
    (``docs/performance.md``).
``paper``
    Trains each experiment until it has reached its best level: at least 10
    cycles, then until 6 cycles have passed without a better cycle (seed-mean
    successes), at most 60.

Outputs (in ``--out``): ``table2.md``, ``table2.csv``, ``fig2_trajectories.png``,
``fig3_learning.png``, ``fig4_value_surface.png`` and ``value_surface_<exp>.npz``
(two-link arms, AHC experiments), ``metrics.csv`` of all experiments, and each
experiment's run directory under ``runs/`` (readable by ``armrl evaluate``).
:mod:`armrl.tools.links` runs a reproduction per arm of two to five links
(``armrl reproduce --links``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from armrl.errors import ConfigError
from armrl.learn.agents import select_lanes
from armrl.model.data import resolve
from armrl.model.scene import Scene, load_scene
from armrl.tools.precompile import Precompiler
from armrl.tools.report import (
    fig2_trajectories,
    fig3_learning,
    fig4_value_surface,
    table2_rows,
    value_surface,
    write_table2,
)
from armrl.train.presets import EXPERIMENTS, TrainConfig, preset
from armrl.train.runs import (
    foreign_entries,
    load_agents,
    plain_file,
    read_config,
    read_metrics,
    write_agents,
    write_config,
    write_metrics,
    write_summary,
)
from armrl.train.trainer import COMPILE_NOTICE, Trainer, evaluate


@dataclass(frozen=True)
class Budget:
    """How long each experiment trains."""

    min_cycles: int
    max_cycles: int
    patience: int
    seeds: int


BUDGETS = {
    "quick": Budget(min_cycles=4, max_cycles=4, patience=0, seeds=4),
    "paper": Budget(min_cycles=10, max_cycles=60, patience=6, seeds=4),
}


def _done(successes: list[float], budget: Budget) -> bool:
    cycle = len(successes)
    if cycle >= budget.max_cycles:
        return True
    best = int(np.argmax(successes)) + 1
    return cycle >= budget.min_cycles and cycle - best >= budget.patience


OUTPUTS = (
    "table2.md",
    "table2.csv",
    "metrics.csv",
    "fig2_trajectories.png",
    "fig3_learning.png",
    "fig4_value_surface.png",
    *(f"value_surface_{name}.npz" for name in EXPERIMENTS),
)


OWN_FILES = frozenset({*OUTPUTS, *(f"{name}.tmp" for name in OUTPUTS)})


def _foreign_runs(runs: Path) -> list[str]:
    """The entries of a reproduction's ``runs/`` that are not armrl's run directories."""
    foreign = []
    for run in runs.iterdir():
        if run.name not in EXPERIMENTS or run.is_symlink() or not run.is_dir():
            foreign.append(run.name)
            continue
        foreign += [f"{run.name}/{name}" for name in foreign_entries(run)]
    return foreign


def _foreign_reproduction(out: Path) -> list[str]:
    """The entries of ``out`` (paths below it) that are not a reproduction's."""
    return _foreign(out, OWN_FILES, {"runs": _foreign_runs})


def _foreign(out: Path, files: frozenset[str], folders: dict) -> list[str]:
    """The entries of ``out`` that are neither plain files named in ``files`` nor folders
    named in ``folders`` (each checked by its function, which lists its foreign entries)."""
    foreign = []
    for p in out.iterdir():
        if p.name in folders and p.is_dir() and not p.is_symlink():
            foreign += [f"{p.name}/{name}" for name in folders[p.name](p)]
        elif not (p.name in files and plain_file(p)):
            foreign.append(p.name)
    return foreign


def _remove_contents(folder: Path) -> None:
    """Delete everything in ``folder``: only after :func:`_foreign` found nothing foreign
    (plain files and real folders of armrl's, no links)."""
    for path in sorted(folder.iterdir()):
        if path.is_dir() and not path.is_symlink():
            _remove_contents(path)
            path.rmdir()
        else:
            path.unlink()


def prepare_out(
    out: Path,
    force: bool = False,
    files: tuple[str, ...] = (),
    parts: tuple[str, ...] = (),
    resume: bool = False,
) -> None:
    """Make ``out`` ready for a reproduction, as ``armrl train`` treats its ``--out``: a new
    or empty folder, or, with ``force``, one that holds only an earlier reproduction, which
    is deleted first.

    With ``files`` or ``parts``, ``out`` is a reproduction of several parts instead
    (:mod:`armrl.tools.links`): its own ``files`` (and their ``.tmp``) at the top, and
    subfolders named in ``parts``, each a reproduction.  With ``resume``, an earlier
    reproduction is kept, for :func:`reproduce` to take its finished runs.

    Raises
    ------
    armrl.ConfigError
        For a folder that holds other files (nothing is deleted), or an earlier
        reproduction without ``force``.
    """
    if not out.is_dir() or not any(out.iterdir()):
        return
    if files or parts:
        own = frozenset({*files, *(f"{name}.tmp" for name in files)})
        foreign = _foreign(out, own, dict.fromkeys(parts, _foreign_reproduction))
    else:
        foreign = _foreign_reproduction(out)
    if foreign:
        raise ConfigError(
            f"{out}: holds files that are not a reproduction ({', '.join(sorted(foreign))}); "
            "name a new or empty folder"
        )
    if resume:
        return
    if not force:
        raise ConfigError(
            f"{out} already holds a reproduction; use --force to overwrite it, --resume to "
            "keep its finished runs, or another --out"
        )
    _remove_contents(out)  # every entry checked above: only armrl's files, no links


def finished_run(run: Path, config: TrainConfig, rule: Budget) -> tuple | None:
    """``(config, rows)`` of the run in ``run`` if it was finished with ``config`` (apart from
    its cycles) under ``rule`` (as many cycles as the rule ran, by its own metrics), with
    its agents, metrics and summary written; else None."""
    names = ("config.toml", "metrics.csv", "agents.npz", "summary.json")
    if not all(plain_file(run / name) for name in names):
        return None
    try:
        stored = read_config(run)
        rows = read_metrics(run)
    except (ConfigError, OSError, ValueError, KeyError):
        return None
    if replace(stored, cycles=config.cycles) != config:
        return None
    lanes = len({row["seed"] for row in rows})
    means = [
        float(np.mean([r["successes"] for r in rows if r["cycle"] == cycle]))
        for cycle in range(1, stored.cycles + 1)
    ]
    complete = len(rows) == lanes * stored.cycles and lanes == config.seeds
    done = all(not _done(means[:k], rule) for k in range(1, len(means))) and _done(means, rule)
    return (stored, rows) if complete and done else None


def configure(
    budget: str = "quick",
    cycles: int | None = None,
    seeds: int | None = None,
    trials: int = 5000,
    scene_path: str | None = None,
    package_dirs: tuple[str, ...] = (),
    experiments: tuple[str, ...] = EXPERIMENTS,
    greedy_trials: int = 1000,
    table1: bool = False,
) -> tuple[Budget, dict[str, TrainConfig], Scene]:
    """The checks and the configurations of :func:`reproduce` (its parameters), before any
    work: the budget rule it runs, each experiment's configuration and the scene.

    Raises
    ------
    armrl.ConfigError
        For an unknown experiment or budget, counts below 1 or a bad scene.
    """
    unknown = sorted(set(experiments) - set(EXPERIMENTS))
    if unknown or not experiments:
        raise ConfigError(f"experiments: unknown {unknown}; choose from {list(EXPERIMENTS)}")
    if budget not in BUDGETS:
        raise ConfigError(f"budget: must be one of {list(BUDGETS)}, got {budget!r}")
    for key, value in (("cycles", cycles), ("greedy_trials", greedy_trials)):
        if value is not None and value < 1:
            raise ConfigError(f"{key}: must be >= 1, got {value}")
    rule = BUDGETS[budget]
    if cycles is not None:
        rule = Budget(min_cycles=cycles, max_cycles=cycles, patience=0, seeds=rule.seeds)
    lanes = seeds or rule.seeds
    configs = {
        name: preset(
            name,
            table1=table1,
            seeds=lanes,
            trials=trials,
            scene=str(resolve("scenes", scene_path).resolve()) if scene_path else "",
            package_dirs=tuple(str(Path(folder).resolve()) for folder in package_dirs),
        )
        for name in experiments
    }
    scene = load_scene(scene_path, package_dirs=package_dirs)
    return rule, configs, scene


def reproduce(
    out: Path,
    budget: str = "quick",
    cycles: int | None = None,
    seeds: int | None = None,
    trials: int = 5000,
    scene_path: str | None = None,
    package_dirs: tuple[str, ...] = (),
    experiments: tuple[str, ...] = EXPERIMENTS,
    greedy_trials: int = 1000,
    table1: bool = False,
    force: bool = False,
    log: Callable[[str], None] = print,
    resume: bool = False,
) -> dict:
    """Run the reproduction and write its tables and figures into ``out``.

    Parameters
    ----------
    out
        Output directory (created).
    budget
        ``"quick"`` or ``"paper"`` (see the module docstring).
    cycles
        Train exactly this many cycles instead of the budget's rule.
    seeds
        Learners per experiment (default: the budget's).
    trials
        Trials per cycle (the paper's 5000).
    scene_path
        Scene file (default: the packaged ``scenes/paper.toml``).
    package_dirs
        Folders searched first for the URDF's ``package://`` packages (``--package-dir``),
        recorded in each run's configuration as absolute paths.
    experiments
        Which of the four to run.
    greedy_trials
        Trials per seed of the greedy evaluation.
    table1
        Table 1's parameters exactly, without armrl's deviations (for ablations).
    force
        Overwrite an earlier reproduction in ``out`` (:func:`prepare_out`).
    log
        Receives a line when it starts, one per cycle, and one at the end.
    resume
        Keep an earlier reproduction in ``out`` and take each experiment's run that it
        finished with this very configuration and budget (:func:`finished_run`), instead of
        training it again; the others are trained.  Tables and figures are written anew.

    Returns
    -------
    dict
        ``{"results": ..., "table2": rows, "wall_seconds": ...}``.

    Raises
    ------
    armrl.ConfigError
        For an unknown experiment or budget, counts below 1, a bad scene, or an ``out``
        that :func:`prepare_out` refuses; all before any training.
    """
    rule, configs, scene = configure(
        budget, cycles, seeds, trials, scene_path, package_dirs, experiments, greedy_trials, table1
    )
    prepare_out(out, force and not resume, resume=resume)
    log(f"armrl reproduce: budget {budget} -> {out}")
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results, trained = {}, {}
    # the first run after an install: later kernels compile on another core meanwhile
    with Precompiler(list(configs.values()), log) as precompiler:
        for name, config in configs.items():
            precompiler.wait(config.agent.kind)
            run_dir = out / "runs" / name
            kept = finished_run(run_dir, config, rule) if resume else None
            if kept is not None:
                config, rows, agent = kept[0], kept[1], load_agents(run_dir, kept[0], scene)
                log(f"{name:8s} kept: {config.cycles} cycles already trained in {run_dir}")
                greedy = evaluate(scene, agent, config.control, greedy_trials, greedy=True)
                seconds = json.loads((run_dir / "summary.json").read_text())["wall_seconds"]
                results[name] = {"rows": rows, "greedy": greedy, "trials": trials,
                                 "memory": agent.memory_bytes, "fill": agent.fill(),
                                 "seconds": seconds}  # fmt: skip
                trained[name] = (agent, config.control)
                continue
            trainer = Trainer(config, scene=scene)
            if trainer.compiling():
                log(f"{name:8s} {COMPILE_NOTICE.format(kind=trainer.agent.kind.upper())}")
            run_dir.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            means: list[float] = []
            while not means or not _done(means, rule):
                rows = trainer.run_cycle()
                means.append(float(np.mean([r["successes"] for r in rows])))
                steps = np.mean([r["mean_steps"] for r in rows])
                log(
                    f"{name:8s} cycle {trainer.cycle:3d}  successes {means[-1]:7.1f}/{trials}  "
                    f"steps/trial {steps:6.2f}  ({time.perf_counter() - started:6.1f} s)"
                )
            trainer.config = config = replace(config, cycles=trainer.cycle)  # as the budget ran it
            write_config(run_dir, config)
            write_metrics(run_dir, trainer.rows)
            write_agents(run_dir, trainer)
            seconds = time.perf_counter() - t0
            write_summary(run_dir, trainer, seconds)
            greedy = evaluate(scene, trainer.agent, config.control, greedy_trials, greedy=True)
            results[name] = {
                "rows": trainer.rows,
                "greedy": greedy,
                "trials": trials,
                "memory": trainer.agent.memory_bytes,
                "fill": trainer.agent.fill(),
                "seconds": seconds,
            }
            trained[name] = (trainer.agent, config.control)
    rows = table2_rows(results)
    write_table2(out, rows, trials, greedy_trials)
    write_metrics(out, [row for res in results.values() for row in res["rows"]])
    fig3_learning(out, results)
    starts = 5
    fig2_trajectories(
        out,
        scene,
        {
            name: (select_lanes(agent, np.zeros(starts, int)), control)
            for name, (agent, control) in trained.items()
        },
        starts,
    )
    if scene.arm.n_joints == 2:
        surfaces = {}
        for name, (agent, _) in trained.items():
            if agent.kind == "ahc":
                surfaces[name] = value_surface(scene, agent)
                np.savez(out / f"value_surface_{name}.npz", **surfaces[name])
        if surfaces:
            fig4_value_surface(out, scene, surfaces)
    else:
        log("Figure 4 (V over theta_1, theta_2) applies to two-link arms only: skipped")
    wall = time.perf_counter() - started
    log(f"reproduction done in {wall:.1f} s; wrote {out}")
    return {"results": results, "table2": rows, "wall_seconds": wall}
