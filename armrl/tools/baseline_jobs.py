"""Baseline seeds on several cores: ``armrl baseline --jobs`` and ``armrl merge``.

SB3 trains one model per process, so :func:`~armrl.tools.baseline.train_baseline` trains a
run's seeds one after another.  Its seeds are independent, and seed ``s`` trains the same
way whichever run it is part of: its model, its VecEnv and its trials are all seeded by
``s`` alone.  So a run's seeds can be trained as separate runs of one seed each, at once
in separate processes or on separate machines, and merged into the run they would have
been.  The merged ``metrics.csv`` is the rows of its parts, in order of seed; its
``summary.json`` holds their seeds, and its models are theirs.

:func:`train_jobs` trains a run's seeds ``jobs`` at a time, each as a part in
``OUT/parts/seed-<K>/`` (its rows grow there as it trains), and merges each part into
``OUT`` as it ends, so that a run stopped partway keeps the seeds it finished, as a
sequential run does.  :func:`merge_baselines` merges runs made apart.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import multiprocessing
import shutil
import signal
import time
from pathlib import Path

import tomli_w

from armrl.config import from_table, to_table
from armrl.errors import ConfigError
from armrl.tools.baseline import (
    BaselineConfig,
    read_baseline,
    resolved,
    train_baseline,
    weight_files,
    write_summary,
)
from armrl.train.checkpoint import atomic_open

PARTS = "parts"
# what the parts' summaries must share, besides their configurations
SHARED = ("sb3_version", "torch_version", "sb3_kwargs")


def check_parts(
    parts: list[Path], config: BaselineConfig | None = None
) -> tuple[BaselineConfig, list[dict]]:
    """The configuration of the run that baseline runs of one setting and different seeds
    make up, and their summaries; nothing is written.

    Every part must have finished its seeds (all in its summary), and their
    configurations must agree but for ``seed`` and ``seeds``, as must the versions of SB3
    and torch they trained with and the keyword arguments SB3 was given.  Their seeds must
    not overlap.  The run's configuration is theirs with ``seed`` their lowest and
    ``seeds`` their count, their seeds running from the lowest without a gap; or
    ``config``, the run they are some of the seeds of (:func:`train_jobs`), unchecked.

    Raises
    ------
    armrl.ConfigError
        Naming the part and what does not fit.
    """
    parts = [Path(p) for p in parts]
    if not parts:
        raise ConfigError("merge: no runs given")
    summaries, configs = [], []
    for part in parts:
        path = part / "summary.json"
        if not path.is_file():
            raise ConfigError(f"{part}: no summary.json (no seed finished training)")
        summary, config_of = json.loads(path.read_text()), read_baseline(part)
        # every seed it was given finished: its summary's "complete" (which a summary
        # written before that key existed lacks)
        given = range(config_of.seed, config_of.seed + config_of.seeds)
        if sorted(int(seed) for seed in summary["seeds"]) != list(given):
            raise ConfigError(f"{part}: stopped before its last seed ended (not complete)")
        summaries.append(summary)
        configs.append(config_of)
    first, first_summary = configs[0], summaries[0]
    seeds: set[str] = set()
    for part, mine, summary in zip(parts, configs, summaries, strict=True):
        differ = [
            key
            for key, value in dataclasses.asdict(mine).items()
            if key not in ("seed", "seeds") and value != getattr(first, key)
        ] + [key for key in SHARED if summary[key] != first_summary[key]]
        if differ:
            raise ConfigError(
                f"{part}: its {', '.join(differ)} differ from {parts[0]}'s; only runs of "
                "one setting merge"
            )
        overlap = sorted(set(summary["seeds"]) & seeds, key=int)
        if overlap:
            raise ConfigError(f"{part}: seed(s) {', '.join(overlap)} are in another part too")
        seeds |= set(summary["seeds"])
    numbers = sorted(int(s) for s in seeds)
    if config is None:
        if numbers != list(range(numbers[0], numbers[0] + len(numbers))):
            raise ConfigError(
                f"the seeds {', '.join(map(str, numbers))} have a gap; a run's seeds "
                "run from its first without one"
            )
        config = dataclasses.replace(first, seed=numbers[0], seeds=len(numbers))
    return config, summaries


def merge_baselines(
    parts: list[Path],
    out: Path,
    config: BaselineConfig | None = None,
    extra: dict | None = None,
) -> dict:
    """Merge baseline runs of one setting and different seeds into the run ``out``, and
    return its summary.

    The parts are checked first (:func:`check_parts`, which gives the merged run's
    configuration).  ``out`` gets that configuration, ``metrics.csv`` with every part's
    rows in order of seed, each part's models (copied), and a summary with every part's
    seeds, ``complete`` once they are all of the configuration's.  The summary's
    ``wall_seconds`` is the sum of the parts'; ``extra`` is added to it, over that.
    """
    parts = [Path(p) for p in parts]
    config, summaries = check_parts(parts, config)
    seeds = {seed: entry for summary in summaries for seed, entry in summary["seeds"].items()}
    numbers = sorted(int(s) for s in seeds)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "config.toml", "w") as fh:
        fh.write(tomli_w.dumps(to_table(config)))
    _merge_metrics(parts, out)
    for part in parts:  # a seed's model never changes: each is copied once, whole or not at all
        for path in weight_files(part):
            if not (out / path.name).exists():
                with open(path, "rb") as src, atomic_open(out / path.name) as dst:
                    shutil.copyfileobj(src, dst)
    summary = {
        **{key: summaries[0][key] for key in ("experiment", "algorithm", *SHARED)},
        "hyperparameters": config.hyperparameters,
        "seeds": {str(s): seeds[str(s)] for s in numbers},
        "complete": numbers == list(range(config.seed, config.seed + config.seeds)),
        "wall_seconds": round(sum(s["wall_seconds"] for s in summaries), 3),
        "config": dataclasses.asdict(config),
        **(extra or {}),
    }
    write_summary(out, summary)
    return summary


def _merge_metrics(parts: list[Path], out: Path) -> None:
    """``out/metrics.csv``: the parts' rows as they were written, in order of seed."""
    header, rows = None, []
    for part in parts:
        with open(part / "metrics.csv", newline="") as fh:
            reader = csv.DictReader(fh)
            if header is not None and reader.fieldnames != header:
                raise ConfigError(f"{part}: its metrics.csv has other columns")
            header = reader.fieldnames
            rows += list(reader)
    rows.sort(key=lambda row: (int(row["seed"]), int(row["cycle"])))
    with atomic_open(out / "metrics.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)


def _train_part(task: tuple[str, dict]) -> str:
    """Train one part (a worker process's task: its directory and configuration table)
    and return its directory."""
    part, table = task
    train_baseline(Path(part), from_table(BaselineConfig, table), log=lambda line: None)
    return part


def parts_folder(out: Path) -> Path | None:
    """``OUT/parts``, where a run of :func:`train_jobs` keeps its parts, if it is a real
    folder (``None`` if it is absent or a link)."""
    folder = Path(out) / PARTS
    return folder if folder.is_dir() and not folder.is_symlink() else None


def part_dirs(out: Path) -> list[Path]:
    """The part directories a run of :func:`train_jobs` has left in ``out`` (none once
    every part has been merged; never a link)."""
    return sorted(
        p for p in (Path(out) / PARTS).glob("seed-*") if p.is_dir() and not p.is_symlink()
    )


def remove_parts(out: Path) -> None:
    """Delete the parts a stopped run of :func:`train_jobs` left in ``out``
    (``armrl baseline --force``): their run files and weights only.

    Raises
    ------
    armrl.ConfigError
        For anything else in ``OUT/parts``, naming it; nothing is deleted then.
    """
    from armrl.train.runs import clear_run, foreign_entries

    folder = parts_folder(out)
    if folder is None:
        return
    parts = part_dirs(out)
    others = [p.name for p in folder.iterdir() if p not in parts]
    for part in parts:  # everything checked before anything is deleted
        weights = weight_files(part, removable=True)
        others += [f"{part.name}/{name}" for name in foreign_entries(part, weights)]
    if others:
        raise ConfigError(f"--force: {folder} holds {', '.join(sorted(others))}, not only parts")
    for part in parts:
        clear_run(part, weight_files(part, removable=True))
        part.rmdir()
    folder.rmdir()


def train_jobs(out: Path, config: BaselineConfig, jobs: int, log=print) -> dict:
    """Train the baseline run ``out`` with ``jobs`` seeds at a time, each in its own
    process (one seed's run in ``OUT/parts/seed-<K>/``), and return its summary.

    As each seed ends its part is merged into ``out`` (:func:`merge_baselines`) with the
    ones that ended before it; once every seed has ended the parts are deleted.  The
    summary records ``jobs``, and its ``wall_seconds`` is the run's own, from start to end.
    A worker's error, or Ctrl-C, stops the others.  ``log`` hears a line per seed.
    """
    out, config = Path(out), resolved(config)
    seeds = range(config.seed, config.seed + config.seeds)
    tasks = [
        (
            str(out / PARTS / f"seed-{seed}"),
            to_table(dataclasses.replace(config, seed=seed, seeds=1)),
        )
        for seed in seeds
    ]
    done: list[Path] = []
    started = time.perf_counter()
    context = multiprocessing.get_context("spawn")  # torch's and numba's threads do not fork
    # Ctrl-C reaches the workers too: they leave it to this process, whose leaving the pool
    # terminates them
    ignore = functools.partial(signal.signal, signal.SIGINT, signal.SIG_IGN)
    with context.Pool(min(jobs, config.seeds), initializer=ignore) as pool:
        for part in pool.imap_unordered(_train_part, tasks):
            done.append(Path(part))
            done.sort(key=lambda p: int(p.name.removeprefix("seed-")))
            wall = round(time.perf_counter() - started, 3)
            summary = merge_baselines(done, out, config, {"jobs": jobs, "wall_seconds": wall})
            seed = Path(part).name.removeprefix("seed-")
            mine = summary["seeds"][seed]
            log(f"seed {seed}: {mine['final']['successes']} successes in the last row, "
                f"{mine['wall_seconds']:.0f} s ({mine['env_steps_per_second']:.0f} env "
                f"steps/s); {len(done)} of {config.seeds} seeds done")  # fmt: skip
    remove_parts(out)
    return summary
