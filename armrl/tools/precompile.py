"""A reproduction's later kernels compiled in a second process while its first experiment trains.

The first ``armrl reproduce`` after armrl is installed or edited compiles a fused training
kernel per learner (:mod:`armrl.train.fused`: AHC's and Q's, 10 to 15 s each) and the
kernels of Figure 2's rollouts (the reference loop's act, step and tally).  A reproduction
trains its four lanes on one thread (too few lanes to split), so on a machine of two
cores or more the other core idles while the first kernel compiles and its experiments
train.  :class:`Precompiler` starts one process there that compiles, into numba's cache,
what the later experiments and the figures will ask for (:func:`warm_up`); the main
process, before an experiment whose kernel that process compiles, waits until numba's
cache holds the kernel or the process has ended.  Whatever it did not compile is compiled
where it is needed, as without it, so the results are the same either way; the second
process only runs tiny copies of the experiments and writes nothing but numba's cache.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from armrl.jit import cacheable, cached
from armrl.sim import BatchSim
from armrl.sim.starts import sample_starts
from armrl.sim.step import control_step
from armrl.sim.threads import cores
from armrl.tools.report import rollouts
from armrl.train import fused
from armrl.train.presets import TrainConfig
from armrl.train.trainer import Trainer, evaluate

# how long the main process waits for a kernel the second process compiles before it
# compiles the kernel itself (the second process compiles one in about 15 s on an idle core)
WAIT_SECONDS = 300.0
POLL_SECONDS = 0.05


def warm_up(configs: Sequence[TrainConfig], train: Sequence[str]) -> None:
    """Compile into numba's cache what ``configs``' experiments compile.

    For each learner kind in ``train`` not yet compiled, one experiment of that kind
    trains one cycle of two trials on one lane and is evaluated greedily for one trial
    (the fused kernel); then every experiment's untrained learner runs one greedy rollout
    (:func:`armrl.tools.report.rollouts`, Figure 2's kernels).  The kernels' argument
    types do not depend on the number of lanes or trials, so these are the
    specialisations the full experiments load.

    Parameters
    ----------
    configs
        The experiments, in the order they will run.
    train
        The learner kinds whose training kernels to compile.
    """
    for config in configs:  # once a kind's kernel is compiled here, compiled() says so
        if config.agent.kind in train and not fused.compiled(config.agent.kind):
            trainer = Trainer(replace(config, seeds=1, trials=2, cycles=1, threads=1))
            trainer.run_cycle()
            evaluate(trainer.scene, trainer.agent, config.control, 1, greedy=True, threads=1)
    for config in configs:
        trainer = Trainer(replace(config, seeds=1, trials=1, cycles=1, threads=1))
        start = sample_starts(BatchSim(trainer.scene, 1), np.random.default_rng(0), 1)
        rollouts(trainer.scene, trainer.agent, config.control, start)


def _second_process(configs: Sequence[TrainConfig], train: Sequence[str]) -> None:
    """:func:`warm_up` with its output discarded: the terminal is the main process's."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    warm_up(configs, train)


class Precompiler:
    """The second process of a reproduction's first run (see the module docstring).

    Parameters
    ----------
    configs
        The experiments to be trained, in order.
    log
        Receives one line when the process starts.
    """

    def __init__(self, configs: Sequence[TrainConfig], log: Callable[[str], None]) -> None:
        configs = list(configs)
        first = configs[0].agent.kind if configs else ""
        later = {c.agent.kind for c in configs} - {first}
        self.kinds = sorted(k for k in later if not fused.compiled(k))
        figures = not cached(control_step)
        self.log = log
        self.process: multiprocessing.process.BaseProcess | None = None
        handed = cacheable(fused.ahc_steps) and cacheable(fused.q_steps)  # via numba's cache
        if cores() < 2 or not handed or not (self.kinds or figures):
            return
        context = multiprocessing.get_context("spawn")
        self.process = context.Process(
            target=_second_process, args=(configs, self.kinds), name="armrl-precompile", daemon=True
        )
        self.process.start()
        what = [f"the {k.upper()} training kernel" for k in self.kinds]
        what += ["the figures' kernels"] if figures else []
        log(f"compiling {' and '.join(what)} in a second process while the first experiment trains")

    def wait(self, learner: str) -> None:
        """Return once the training kernel of ``learner`` (a kind) is in numba's cache, or
        the second process has ended, or it is not the second process's to compile."""
        if self.process is None or learner not in self.kinds:
            return
        deadline = time.monotonic() + WAIT_SECONDS
        if not fused.compiled(learner) and self.process.is_alive():
            self.log(f"waiting for the second process to compile the {learner.upper()} kernel")
        while not fused.compiled(learner) and self.process.is_alive():
            if time.monotonic() > deadline:
                break
            time.sleep(POLL_SECONDS)

    def __enter__(self) -> Precompiler:
        return self

    def __exit__(self, kind: type | None, *exc: object) -> None:
        """Wait for the second process to end (it compiles what the figures need next), at
        most :data:`WAIT_SECONDS`, then stop it; stop it at once after an exception."""
        if self.process is None:
            return
        self.process.join(WAIT_SECONDS if kind is None else 0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        self.process = None
