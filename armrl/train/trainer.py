"""The four experiments of Table 1 and the training loop.

A run trains ``S`` independent learners (seeds), one lane each, on the batched
simulator.  Training is in cycles of ``trials`` trials (5000 in the paper), each
of at most ``sim.max_steps`` control steps from a random collision-free start.
Within a cycle every lane runs its own trials; a lane that has finished its
cycle's trials no longer acts, learns or counts until the others have finished
theirs, so cycles end together and a lane's numbers never depend on the lanes
beside it.

Per lane and cycle the loop records the figures of the paper's Figure 3
(successes and steps) and what the pitfalls of this task make worth watching:
collisions, joint-limit hits, time-outs, blow-ups, the mean collision reward and
the critic's value at the trials' start states.

The loop itself is :func:`step_loop` (one ``act``/``step``/``learn`` round trip
through Python per control step), run compiled whole by
:func:`armrl.train.fused.run_lanes` for the numba backend and armrl's own learners,
with bit for bit the same results (``tests/test_fastloop.py``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from armrl.config import field, from_table
from armrl.errors import ConfigError
from armrl.learn.agents import Q_POS_ACTIONS, Q_TOR_ACTIONS, AgentConfig, make_agent
from armrl.model.scene import Scene, load_scene
from armrl.sim.batch import BatchSim, StartSampler
from armrl.train import fused as fastloop
from armrl.train.fused import tally_lane

EXPERIMENTS = ("ahc-pos", "ahc-tor", "q-pos", "q-tor")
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

# Table 1 of the paper.  Deviations are applied from ``DEVIATIONS`` below; the measured
# reasons are in docs/learning.md.
TABLE1 = {
    "ahc-pos": {"kind": "ahc", "alpha": 0.1, "beta": 0.005, "sigma_start": 0.1},
    "ahc-tor": {"kind": "ahc", "alpha": 0.1, "beta": 0.5, "sigma_start": 10.0},
    "q-pos": {"kind": "q", "beta": 0.5, "actions": Q_POS_ACTIONS},
    "q-tor": {"kind": "q", "beta": 0.5, "actions": Q_TOR_ACTIONS},
}
DEVIATIONS = {
    # Table 1's beta = 0.005 collapses AHC-POS (successes fall from 10 % to 1 % in six
    # cycles, trials end in time-outs); ten times smaller learns to 98 % in six cycles.
    "ahc-pos": {"beta": 0.0005},
    # Table 1's sigma_start = 10 Nm throws this 0.5 kg-per-link arm into its joint limits in
    # 3.6 steps on average; after 8 cycles it still succeeds in under 1 % of trials.  With
    # 2 Nm it succeeds in 86 % of trials in cycle 6 (mean of 4 seeds).
    "ahc-tor": {"sigma_start": 2.0},
}
CONTROL = {"ahc-pos": "position", "ahc-tor": "torque", "q-pos": "position", "q-tor": "torque"}


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run: experiment, budget, scene and learner."""

    experiment: str = field("ahc-pos", choices=EXPERIMENTS)
    control: str = field("position", choices=("position", "torque"))
    cycles: int = field(10, ge=1, doc="training cycles")
    trials: int = field(5000, ge=1, doc="trials per cycle (the paper's 5000)")
    seeds: int = field(1, ge=1, le=4096, doc="independent learners, one lane each")
    seed: int = field(0, ge=0, doc="seed of lane 0; lane k uses seed + k")
    threads: int = field(1, ge=1, le=64, doc="threads for Pinocchio's batched calls")
    scene: str = field("", doc="scene file (default: the packaged scenes/paper.toml)")
    urdf: str = field("", doc="URDF to use instead of the scene's")
    agent: AgentConfig = field(AgentConfig())

    def __post_init__(self) -> None:
        """The learner and the control mode must be the experiment's (Table 1)."""
        kind, control = TABLE1[self.experiment]["kind"], CONTROL[self.experiment]
        if self.agent.kind != kind:
            raise ConfigError(
                f"agent.kind: experiment {self.experiment} uses {kind!r}, got {self.agent.kind!r}"
            )
        if self.control != control:
            raise ConfigError(
                f"control: experiment {self.experiment} uses {control!r}, got {self.control!r}"
            )


def preset(experiment: str, table1: bool = False, **overrides) -> TrainConfig:
    """The configuration of one of the four experiments.

    Parameters
    ----------
    experiment
        ``ahc-pos``, ``ahc-tor``, ``q-pos`` or ``q-tor``.
    table1
        Use Table 1's values exactly, without armrl's measured :data:`DEVIATIONS`.
    overrides
        Further :class:`TrainConfig` fields.
    """
    if experiment not in EXPERIMENTS:
        raise ConfigError(f"experiment: must be one of {list(EXPERIMENTS)}, got {experiment!r}")
    values = dict(TABLE1[experiment])
    if not table1:
        values.update(DEVIATIONS.get(experiment, {}))
    agent = AgentConfig(**values)
    base = TrainConfig(experiment=experiment, control=CONTROL[experiment], agent=agent)
    return dataclasses.replace(base, **overrides)


def config_from_table(
    table: dict, experiment: str | None = None, table1: bool = False
) -> TrainConfig:
    """A :class:`TrainConfig` from a TOML table, on top of the experiment's preset."""
    name = experiment or table.get("experiment", "ahc-pos")
    base = dataclasses.asdict(preset(name, table1=table1))
    merged = _merge(base, table)
    merged["experiment"] = name
    return from_table(TrainConfig, merged)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


@nb.njit(cache=True)
def tally(event, reward, active, done, trials, counts):  # pragma: no cover
    """Add one control step of every active lane to its cycle counters.

    ``counts[:, k]``: 0 steps, 1 successes, 2 collisions, 3 joint limits, 4 time-outs,
    5 blow-ups, 6 sum of collision rewards.
    """
    for b in range(event.shape[0]):
        if active[b]:
            tally_lane(b, event[b], reward[b], done[b], trials, counts)


def step_loop(
    sim: BatchSim,
    sampler: StartSampler,
    agent,
    active: np.ndarray,
    trials: np.ndarray,
    counts: np.ndarray,
    target: int,
    v_start: np.ndarray | None = None,
    greedy: bool = False,
    on_step: Callable[[int, int], None] | None = None,
    every: int = 1,
) -> None:
    """Run the active lanes until each has ended ``target`` trials, one control step per
    iteration in Python: the reference of :func:`armrl.train.fused.run_lanes` (same
    arguments), and the loop for other backends and agents.

    Per step: the active lanes act, every lane is stepped, the active lanes learn (when
    ``v_start`` is given: training) and are tallied, lanes that have ended ``target``
    trials stop, and the others whose trial ended get a new start (where training adds
    the critic's value to ``v_start``).  ``on_step(trials, successes)`` hears the
    totals after every ``every`` steps (or as many as it answered last time, see
    :func:`armrl.train.fused.next_call`) and after the last.
    """
    learn = v_start is not None
    until = fastloop.next_call(None, every)  # steps until the next call of on_step
    while active.any():
        action = agent.act(sim.observation(), greedy=greedy, active=active)
        result = sim.step(action)
        done = result.terminated | result.truncated
        if learn:
            agent.learn(sim.observation(), result.reward, result.terminated, done, active)
        tally(result.event, result.reward, active, done, trials, counts)
        active &= trials < target
        restart = np.flatnonzero(done & active)
        if restart.size:
            sampler.reset(restart)
            if learn:
                v_start[restart] += agent.value(sim.observation())[restart]
        until -= 1
        if on_step is not None and (until == 0 or not active.any()):
            until = fastloop.next_call(on_step(int(trials.sum()), int(counts[:, 1].sum())), every)


def run_lanes(sim, sampler, agent, *args, **kwargs) -> None:
    """:func:`armrl.train.fused.run_lanes` where it applies, else :func:`step_loop`."""
    fused = fastloop.supported(sim, agent)
    (fastloop.run_lanes if fused else step_loop)(sim, sampler, agent, *args, **kwargs)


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
        self.scene = scene or load_scene(config.scene or None, urdf=config.urdf or None)
        self.seeds = config.seed + np.arange(config.seeds)
        self.sim = BatchSim(self.scene, config.seeds, config.control, config.threads)
        arm = self.scene.arm
        self.sampler = StartSampler(
            self.sim, [np.random.default_rng([int(s), 0]) for s in self.seeds]
        )
        self.agent = make_agent(config.agent, arm.lower, arm.upper, self.seeds)
        self.cycle = 0
        self.rows: list[dict] = []
        self.total_steps = 0

    def run_cycle(
        self, on_step: Callable[[int, int], None] | None = None, every: int = 1
    ) -> list[dict]:
        """Train every lane for one cycle of ``config.trials`` trials; return its metric rows.

        ``on_step(trials, successes)`` is called after every ``every`` control steps (and
        after the cycle's last) with the totals over lanes so far in this cycle (for
        progress bars and live views); if it returns a positive integer ``k``, the next
        call comes ``k`` steps later instead.  Calls are not free: one per step costs
        about 8 microseconds per step in the compiled loop (:mod:`armrl.train.fused`).
        """
        cfg, sim, agent = self.config, self.sim, self.agent
        lanes = np.arange(cfg.seeds)
        counts = np.zeros((cfg.seeds, 7))
        trials = np.zeros(cfg.seeds, dtype=np.int64)
        v_start = np.zeros(cfg.seeds)
        active = np.ones(cfg.seeds, dtype=bool)
        self.sampler.reset(lanes)
        v_start += agent.value(sim.observation())
        run_lanes(sim, self.sampler, agent, active, trials, counts, cfg.trials, v_start,
                  on_step=on_step, every=every)  # fmt: skip
        self.cycle += 1
        self.total_steps += int(counts[:, 0].sum())
        rows = []
        for lane, seed in enumerate(self.seeds):
            c = counts[lane]
            crashes = c[2] + c[3]
            rows.append(
                {
                    "experiment": cfg.experiment,
                    "seed": int(seed),
                    "cycle": self.cycle,
                    "trials": int(trials[lane]),
                    "successes": int(c[1]),
                    "collisions": int(c[2]),
                    "joint_limits": int(c[3]),
                    "timeouts": int(c[4]),
                    "steps": int(c[0]),
                    "mean_steps": c[0] / trials[lane],
                    "blowups": int(c[5]),
                    "collision_reward": c[6] / crashes if crashes else 0.0,
                    "v_start": v_start[lane] / trials[lane],
                }
            )
        self.rows.extend(rows)
        return rows


def evaluate(
    scene: Scene, agent, control: str, trials: int, greedy: bool, seed: int = 12345
) -> dict[str, np.ndarray]:
    """Run a trained batch of learners for ``trials`` trials per lane without learning.

    Returns per-lane arrays ``successes``, ``collisions``, ``joint_limits``,
    ``timeouts``, ``blowups``, ``steps`` and ``mean_steps``.
    """
    batch = agent.batch
    sim = BatchSim(scene, batch, control)
    sampler = StartSampler(sim, [np.random.default_rng([seed, lane]) for lane in range(batch)])
    counts = np.zeros((batch, 7))
    done_trials = np.zeros(batch, dtype=np.int64)
    active = np.ones(batch, dtype=bool)
    saved = agent.rng.copy()
    sampler.reset(np.arange(batch))
    run_lanes(sim, sampler, agent, active, done_trials, counts, trials, greedy=greedy)
    agent.rng[...] = saved
    return {
        "successes": counts[:, 1],
        "collisions": counts[:, 2],
        "joint_limits": counts[:, 3],
        "timeouts": counts[:, 4],
        "blowups": counts[:, 5],
        "steps": counts[:, 0],
        "mean_steps": counts[:, 0] / np.maximum(done_trials, 1),
    }


def elapsed(since: float) -> float:
    """Seconds since ``since`` (``time.perf_counter``)."""
    return time.perf_counter() - since


def default_out(experiment: str) -> Path:
    """``runs/<experiment>-<timestamp>``."""
    return Path("runs") / f"{experiment}-{time.strftime('%Y%m%d-%H%M%S')}"
