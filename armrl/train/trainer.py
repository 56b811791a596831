"""Training runs and evaluation: :class:`Trainer` and :func:`evaluate`.

A run trains ``S`` independent learners (seeds), one lane each, on the batched
simulator.  Training is in cycles of ``trials`` trials (5000 in the paper), each
of at most ``sim.max_steps`` control steps from a random collision-free start.
Within a cycle every lane runs its own trials; a lane that has finished its
cycle's trials no longer acts, learns or counts until the others have finished
theirs, so cycles end together and a lane's numbers never depend on the lanes
beside it.  With a budget of env steps (``config.steps``) a lane that has reached it
sits the later cycles out the same way, and has no rows for them.

Per lane and cycle the loop records the figures of the paper's Figure 3
(successes and steps) and what the pitfalls of this task make worth watching:
collisions, joint-limit hits, time-outs, blow-ups, the mean collision reward and
the critic's value at the trials' start states.

The loop itself is :func:`armrl.train.loop.step_loop` (one ``act``/``step``/``learn``
round trip through Python per control step), run compiled whole by
:func:`armrl.train.fused.run_lanes` for the numba backend and armrl's own learners,
with bit for bit the same results (``tests/test_fused.py``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from armrl.learn.agents import make_agent
from armrl.model.scene import Scene, load_scene
from armrl.sim import BatchSim, StartSampler
from armrl.train import fused
from armrl.train.loop import (
    BLOWUPS,
    COLLISION_REWARD,
    COLLISIONS,
    JOINT_LIMITS,
    STEPS,
    SUCCESSES,
    TIMEOUTS,
    observe,
    step_loop,
)
from armrl.train.presets import TrainConfig

# measured with an empty cache on the idle 2-core VM (2026-12-23), whole `armrl train EXP
# --trials 2 --cycles 1` runs: 16.1 s for AHC-POS, 18.5 s for Q-POS, then 1.5 s and 1.2 s
# for the other control mode of the same learner (docs/performance.md)
COMPILE_NOTICE = (
    "compiling the {kind} training kernel: once after armrl is installed or edited, about "
    "15 s on an idle core (longer on a busy machine); later runs load it from numba's cache"
)
METRIC_COLUMNS = (
    "experiment",
    "seed",
    "cycle",
    "trials",
    "successes",
    "collisions",
    "joint_limits",
    "timeouts",
    "steps",
    "mean_steps",
    "blowups",
    "collision_reward",
    "v_start",
)


def run_lanes(sim, sampler, agent, *args, **kwargs) -> None:
    """:func:`armrl.train.fused.run_lanes` where it applies, else
    :func:`armrl.train.loop.step_loop` (the same arguments, bit for bit the same results)."""
    compiled = fused.supported(sim, agent)
    (fused.run_lanes if compiled else step_loop)(sim, sampler, agent, *args, **kwargs)


class Trainer:
    """The state of a training run: scene, simulator, learners and metrics.

    Parameters
    ----------
    config
        The run's configuration.
    scene
        A loaded scene (default: load ``config.scene``).
    """

    def __init__(self, config: TrainConfig, scene: Scene | None = None) -> None:
        self.config = config
        self.scene = scene or load_scene(
            config.scene or None, urdf=config.urdf or None, package_dirs=config.package_dirs
        )
        self.seeds = config.seed + np.arange(config.seeds)
        self.sim = BatchSim(self.scene, config.seeds, config.control, config.threads)
        arm = self.scene.arm
        self.sampler = StartSampler(
            self.sim, [np.random.default_rng([int(s), 0]) for s in self.seeds]
        )
        self.agent = make_agent(config.agent, arm.lower, arm.upper, self.seeds, arm.continuous)
        self.cycle = 0
        self.rows: list[dict] = []
        self.total_steps = 0

    def compiling(self) -> bool:
        """Whether the next cycle first compiles this learner's training kernel: the first
        run after armrl is installed or edited (:data:`COMPILE_NOTICE`)."""
        return fused.supported(self.sim, self.agent) and not fused.compiled(self.agent.kind)

    def lane_totals(self) -> tuple[np.ndarray, np.ndarray]:
        """The cycles and the env steps each lane has trained so far, ``(B,)`` each,
        counted over its rows."""
        lane = {int(seed): k for k, seed in enumerate(self.seeds)}
        cycles = np.zeros(len(self.seeds), dtype=np.int64)
        steps = np.zeros(len(self.seeds), dtype=np.int64)
        for row in self.rows:
            cycles[lane[int(row["seed"])]] += 1
            steps[lane[int(row["seed"])]] += int(row["steps"])
        return cycles, steps

    def training(self, totals: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The lanes that train in the next cycle ``(B,)``, from ``totals`` (the caller's
        :meth:`lane_totals`, else counted now).

        Every lane while all have trained the same cycles and there is no budget of env
        steps (``config.steps``), as a caller that runs cycles of its own expects, past
        ``config.cycles`` too.  Otherwise each seed counts its own: the lanes that have
        trained fewer than ``config.cycles`` cycles and, with the budget, fewer steps.
        """
        cycles, steps = self.lane_totals() if totals is None else totals
        if not self.config.steps and (cycles == cycles[0]).all():
            return np.ones(len(self.seeds), dtype=bool)
        lanes = cycles < self.config.cycles
        return lanes & (steps < self.config.steps) if self.config.steps else lanes

    @property
    def finished(self) -> bool:
        """Whether the run is over: every lane has trained ``config.cycles`` cycles or,
        with a budget of env steps, reached it (:meth:`training`)."""
        totals = self.lane_totals()
        return not (self.training(totals) & (totals[0] < self.config.cycles)).any()

    def last_rows(self) -> list[dict]:
        """Each seed's last metric row, in seed order (a seed that stopped at its budget of
        env steps has none in the cycles after)."""
        last = {int(row["seed"]): row for row in self.rows}
        return [last[int(seed)] for seed in self.seeds if int(seed) in last]

    def run_cycle(
        self, on_step: Callable[[int, int], None] | None = None, every: int = 1
    ) -> list[dict]:
        """Train the lanes of :meth:`training` for one cycle of ``config.trials`` trials;
        return their metric rows.  A row's ``cycle`` is its seed's own count of cycles
        (a seed that sat cycles out has no gap in it); :attr:`cycle` is the largest.

        ``on_step(trials, successes)`` is called after every ``every`` control steps (and
        after the cycle's last) with the totals over lanes so far in this cycle (for
        progress bars and live views); if it returns a positive integer ``k``, the next
        call comes ``k`` steps later instead (refused with lanes over threads and
        ``every`` of 64 steps or more: :func:`armrl.train.fused.run_lanes`).  Calls are
        not free: one per step costs about 8 microseconds per step in the compiled loop
        (:mod:`armrl.train.fused`).
        """
        cfg, sim, agent = self.config, self.sim, self.agent
        totals = self.lane_totals()
        active = self.training(totals)
        lanes = np.flatnonzero(active)
        if not lanes.size:
            raise ValueError("every lane has trained its budget: no cycle to run")
        done_cycles = totals[0]
        counts = np.zeros((cfg.seeds, 7))
        trials = np.zeros(cfg.seeds, dtype=np.int64)
        v_start = np.zeros(cfg.seeds)
        self.sampler.reset(lanes)
        v_start += agent.value(observe(sim, agent))
        run_lanes(sim, self.sampler, agent, active, trials, counts, cfg.trials, v_start,
                  on_step=on_step, every=every)  # fmt: skip
        self.cycle = max(self.cycle, int(done_cycles[lanes].max()) + 1)
        self.total_steps += int(counts[:, STEPS].sum())
        rows = []
        for lane in lanes:
            seed, c = self.seeds[lane], counts[lane]
            crashes = c[COLLISIONS] + c[JOINT_LIMITS]
            rows.append(
                {
                    "experiment": cfg.experiment,
                    "seed": int(seed),
                    "cycle": int(done_cycles[lane]) + 1,
                    "trials": int(trials[lane]),
                    "successes": int(c[SUCCESSES]),
                    "collisions": int(c[COLLISIONS]),
                    "joint_limits": int(c[JOINT_LIMITS]),
                    "timeouts": int(c[TIMEOUTS]),
                    "steps": int(c[STEPS]),
                    "mean_steps": c[STEPS] / trials[lane],
                    "blowups": int(c[BLOWUPS]),
                    "collision_reward": c[COLLISION_REWARD] / crashes if crashes else 0.0,
                    "v_start": v_start[lane] / trials[lane],
                }
            )
        self.rows.extend(rows)
        return rows


def evaluation_rng(seed: int, lane: int) -> np.random.Generator:
    """The generator of lane ``lane``'s starts in :func:`evaluate` with ``seed``.

    A lane's starts depend on its generator alone (:class:`~armrl.sim.StartSampler`), so
    any learner given this generator meets seed ``lane``'s starts of a CMAC run's
    evaluation, in the same order.
    """
    return np.random.default_rng([seed, lane])


def evaluate(
    scene: Scene,
    agent,
    control: str,
    trials: int,
    greedy: bool,
    seed: int = 12345,
    threads: int = 0,
) -> dict[str, np.ndarray]:
    """Run a trained batch of learners for ``trials`` trials per lane without learning,
    the lanes split over ``threads`` threads (0: every core; the results are the same).

    Returns per-lane arrays ``successes``, ``collisions``, ``joint_limits``,
    ``timeouts``, ``blowups``, ``steps`` and ``mean_steps``.
    """
    batch = agent.batch
    sim = BatchSim(scene, batch, control, threads)
    sampler = StartSampler(sim, [evaluation_rng(seed, lane) for lane in range(batch)])
    counts = np.zeros((batch, 7))
    done_trials = np.zeros(batch, dtype=np.int64)
    active = np.ones(batch, dtype=bool)
    saved = agent.rng.copy()
    sampler.reset(np.arange(batch))
    run_lanes(sim, sampler, agent, active, done_trials, counts, trials, greedy=greedy)
    agent.rng[...] = saved
    return {
        "successes": counts[:, SUCCESSES],
        "collisions": counts[:, COLLISIONS],
        "joint_limits": counts[:, JOINT_LIMITS],
        "timeouts": counts[:, TIMEOUTS],
        "blowups": counts[:, BLOWUPS],
        "steps": counts[:, STEPS],
        "mean_steps": counts[:, STEPS] / np.maximum(done_trials, 1),
    }


def elapsed(since: float) -> float:
    """Seconds since ``since`` (``time.perf_counter``)."""
    return time.perf_counter() - since


def default_out(experiment: str) -> Path:
    """``runs/<experiment>-<timestamp>``."""
    return Path("runs") / f"{experiment}-{time.strftime('%Y%m%d-%H%M%S')}"
