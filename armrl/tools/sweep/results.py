"""A sweep's results: each point's state and seed metrics, and the outputs made of them:
``sweep.csv`` (a row per point and seed), ``summary.md`` (points ranked by the metric) and
``sweep.png``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from armrl.tools.sweep.spec import Point, Sweep


def seed_results(rows: list[dict], metric: str, trials: int) -> dict[int, dict[str, float]]:
    """Per seed: the sweep's ``metric``, ``final_successes`` and ``final_steps``."""
    by_seed: dict[int, list[dict]] = {}
    for row in rows:
        by_seed.setdefault(int(row["seed"]), []).append(row)
    out = {}
    for seed, seed_rows in sorted(by_seed.items()):
        seed_rows.sort(key=lambda r: r["cycle"])
        last = seed_rows[-1]
        values = {
            "final_successes": float(last["successes"]),
            "final_steps": float(last["mean_steps"]),
            "mean_successes": float(np.mean([r["successes"] for r in seed_rows])),
        }
        match = re.fullmatch(r"cycle_to_(\d+)", metric)
        if match:
            need = int(match.group(1)) / 100 * trials
            hits = [r["cycle"] for r in seed_rows if r["successes"] >= need]
            values[metric] = float(hits[0]) if hits else math.inf
        out[seed] = {
            k: values[k] for k in dict.fromkeys([metric, "final_successes", "final_steps"])
        }
    return out


@dataclass
class State:
    """Where a point stands: its status, the error that failed it, its results by seed
    (:func:`seed_results`) and whether an earlier run had already finished it."""

    status: str = "pending"  # pending | done | failed
    error: str = ""
    results: dict[int, dict[str, float]] = dataclasses.field(default_factory=dict)
    skipped: bool = False


def format_value(value: Any) -> str:
    """A value as progress lines, labels and ``summary.md`` show it (4 significant digits)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.4g}"
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def _csv_value(value: Any) -> str:
    """A value as ``sweep.csv`` holds it: as :func:`format_value`, floats in full."""
    return repr(value) if isinstance(value, float) else format_value(value)


class Results:
    """The state of every point of a sweep and the outputs in its directory ``out``."""

    def __init__(self, sweep: Sweep, out: Path) -> None:
        self.sweep, self.out = sweep, out
        self.states = {p.id: State() for p in sweep.points}

    def label(self, point: Point) -> str:
        """The point's swept values, ``key=value ...`` (``(base)`` if none)."""
        return " ".join(f"{k}={format_value(v)}" for k, v in point.params.items()) or "(base)"

    def columns(self) -> list[str]:
        """The columns of ``sweep.csv``."""
        metrics = list(dict.fromkeys([self.sweep.metric, "final_successes", "final_steps"]))
        return ["point", *self.sweep.keys, "seed", "status", *metrics, "error"]

    def write_csv(self) -> None:
        """Write ``sweep.csv`` (atomically): a row per point and seed."""
        cols = self.columns()
        metrics = cols[len(self.sweep.keys) + 3 : -1]
        tmp = self.out / "sweep.csv.tmp"
        with open(tmp, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(cols)
            for point in self.sweep.points:
                state = self.states[point.id]
                params = [_csv_value(point.params[k]) for k in self.sweep.keys]
                for seed in self.sweep.seeds:
                    res = state.results.get(seed)
                    values = [_csv_value(res[m]) if res else "" for m in metrics]
                    writer.writerow([point.id, *params, seed, state.status, *values, state.error])
        os.replace(tmp, self.out / "sweep.csv")

    def ranked(self) -> list[tuple[Point, dict]]:
        """The finished points, best first, each with the mean, spread and range over seeds
        of the metric, ``final_successes`` and ``final_steps``."""
        rows = []
        for point in self.sweep.points:
            state = self.states[point.id]
            if state.status != "done":
                continue
            stats = {}
            for m in dict.fromkeys([self.sweep.metric, "final_successes", "final_steps"]):
                v = np.array([r[m] for r in state.results.values()])
                finite = np.isfinite(v).all()
                stats[m] = {
                    "mean": float(v.mean()),
                    "std": float(v.std(ddof=1)) if len(v) > 1 and finite else 0.0,
                    "min": float(v.min()),
                    "max": float(v.max()),
                }
            rows.append((point, stats))
        sign = -1 if self.sweep.mode == "max" else 1
        rows.sort(key=lambda item: sign * item[1][self.sweep.metric]["mean"])
        return rows

    def write_summary(self) -> str:
        """Write ``summary.md`` (the ranked table, failed and unrun points); its text."""
        sweep, metric = self.sweep, self.sweep.metric
        ranked = self.ranked()
        n = len(sweep.seeds)
        lines = [
            f"# Sweep {sweep.name}",
            "",
            f"Ranked by {metric} ({'higher' if sweep.mode == 'max' else 'lower'} is better); "
            f"mean ± sample standard deviation [min, max] over {n} seed(s) "
            f"{sweep.seeds[0]}..{sweep.seeds[-1]}.",
            "",
        ]
        head = ["rank", "point", *sweep.keys, metric]
        extra = [m for m in ("final_successes", "final_steps") if m != metric]
        head += extra
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join("---" for _ in head) + "|")
        for rank, (point, stats) in enumerate(ranked, 1):
            mean, std, low, high = (format_value(s) for s in stats[metric].values())
            cells = [str(rank), point.id, *(format_value(point.params[k]) for k in sweep.keys)]
            cells.append(f"{mean} ± {std} [{low}, {high}]")
            cells += [format_value(stats[m]["mean"]) for m in extra]
            lines.append("| " + " | ".join(cells) + " |")
        failed = [p for p in sweep.points if self.states[p.id].status == "failed"]
        pending = [p for p in sweep.points if self.states[p.id].status == "pending"]
        if failed:
            lines += ["", "Failed points (error in the point's error.txt):", ""]
            lines += [f"- {p.id} {self.label(p)}: {self.states[p.id].error}" for p in failed]
        if pending:
            lines += ["", "Not run: " + ", ".join(p.id for p in pending)]
        if metric.startswith("cycle_to_"):
            lines += ["", f"{metric} = inf: not reached within the cycles trained."]
        text = "\n".join(lines) + "\n"
        (self.out / "summary.md").write_text(text)
        return text

    def write_plot(self) -> Path | None:
        """Write ``sweep.png`` (the ranked metric, and the metric against each swept key);
        its path, or None when no point has finished."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        ranked = self.ranked()
        if not ranked:
            return None
        sweep, metric = self.sweep, self.sweep.metric
        panels = 1 + len(sweep.keys)
        fig = Figure(figsize=(4.2 * panels, 3.6), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, panels, squeeze=False)[0]
        ax = axes[0]
        means = [st[metric]["mean"] for _, st in ranked]
        stds = [st[metric]["std"] for _, st in ranked]
        x = np.arange(len(ranked))
        finite = np.isfinite(means)
        ax.bar(x[finite], np.array(means)[finite], yerr=np.array(stds)[finite], capsize=3)
        ax.set_xticks(x, [p.id for p, _ in ranked], rotation=60, fontsize=7)
        ax.set_title(f"points ranked by {metric}", fontsize=9)
        ax.set_ylabel(f"{metric} (mean ± sd over seeds)")
        for ax, key in zip(axes[1:], sweep.keys, strict=True):
            values = [p.params[key] for p, _ in ranked]
            numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
            if numeric:
                xs = np.array(values, dtype=float)
            else:
                labels = list(dict.fromkeys(format_value(v) for v in values))
                xs = np.array([labels.index(format_value(v)) for v in values], dtype=float)
                ax.set_xticks(range(len(labels)), labels, fontsize=8)
                ax.set_xlim(-0.5, len(labels) - 0.5)
            for (point, _), xv in zip(ranked, xs, strict=True):
                seeds = [r[metric] for r in self.states[point.id].results.values()]
                ax.scatter([xv] * len(seeds), seeds, s=10, color="0.6", zorder=1)
            ax.errorbar(xs, means, yerr=stds, fmt="o", color="C1", capsize=3, zorder=2)
            if key in sweep.log_keys:
                ax.set_xscale("log")
            ax.set_xlabel(key)
            ax.set_ylabel(metric)
        path = self.out / "sweep.png"
        fig.savefig(path, dpi=110)
        return path
