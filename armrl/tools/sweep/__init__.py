"""Hyperparameter sweeps: ``armrl sweep SWEEP.toml``, on this machine or on Ray.

A sweep file names a base experiment and configuration, a grid and/or random
samples over any configuration key, the seeds and the metric to rank by::

    experiment = "ahc-pos"          # base experiment (a grid may sweep "experiment" too)
    metric = "final_successes"      # final_successes | final_steps | mean_successes | cycle_to_90
    seeds = 2                       # a count (seeds config.seed, +1, ...) or consecutive [0, 1]

    [config]                        # overrides of the experiment's preset, as ``armrl train``
    trials = 500
    cycles = 2

    [grid]                          # every combination of these values
    experiment = ["ahc-pos", "ahc-tor"]
    "agent.alpha" = [0.05, 0.1]

    [random]                        # ``samples`` draws per grid combination (Ray Tune style)
    "agent.gamma" = { low = 0.9, high = 0.99, log = false }

Instead of a ``[config]`` table, ``config = "PATH"`` names a config TOML file relative
to the sweep file: a run's ``config.toml`` as ``armrl train`` writes it, or a file of
overrides for ``armrl train --config``.  The file's ``experiment`` is then the base
experiment (the grid cannot sweep it) and its lanes ``seed``, ``seed + 1``, ... the
default seeds, so that a sweep with no grid reproduces the run.

Every grid point is one run directory, in the format of ``armrl train``, whose
lanes are the seeds.  The ``local`` backend spreads points over processes; the
``ray`` backend runs each point as a chain of Ray tasks of one cycle each, every
task carrying the point's checkpoint in and out, so that nothing but Ray is
shared between the driver and the cluster's nodes and the driver's ``DIR`` holds
a checkpoint after every cycle.  Training is deterministic per seed, so both
backends write the same numbers.

The output directory holds ``sweep.json`` (the resolved points), one directory
``pNNN`` per point, ``sweep.csv`` (a row per point and seed), ``summary.md``
(points ranked by the metric, mean and spread over seeds) and ``sweep.png``.

Modules: :mod:`~armrl.tools.sweep.spec` (the sweep file and its points),
:mod:`~armrl.tools.sweep.run` (the driver, the backends, ``armrl sweep``),
:mod:`~armrl.tools.sweep.workers` (what the worker processes and Ray tasks run) and
:mod:`~armrl.tools.sweep.results` (the CSV, the ranked summary and the plot).
"""

from armrl.tools.sweep.results import State, seed_results
from armrl.tools.sweep.run import cmd_sweep, run_sweep
from armrl.tools.sweep.spec import Point, Sweep, load_sweep, parse_sweep

__all__ = [
    "Point",
    "State",
    "Sweep",
    "cmd_sweep",
    "load_sweep",
    "parse_sweep",
    "run_sweep",
    "seed_results",
]
