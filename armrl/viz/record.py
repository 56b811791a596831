"""Greedy trials of saved agents, recorded for replays (``armrl view``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armrl.sim import EVENT_NAMES, BatchSim, StartSampler, StepResult
from armrl.train.loop import step_loop
from armrl.train.trainer import evaluation_rng


@dataclass
class Trial:
    """One recorded trial: joint angles ``(T + 1, n)`` from the start, and how it ended."""

    q: np.ndarray
    event: str


def record_trials(
    scene, agent, control: str, trials: int, seed: int = 0, lane: int = 0
) -> list[Trial]:
    """Run the greedy policy of one lane of saved agents from random starts.

    The trials run in :func:`armrl.train.loop.step_loop` with only ``lane`` active; the
    agents' random streams (``agent.rng``) are restored afterwards.

    Parameters
    ----------
    scene, agent, control
        As returned by :func:`armrl.train.runs.load_run` (``config.control``).
    trials
        Number of trials.
    seed
        Seed of the random starts.
    lane
        The agent (lane) to run.

    Returns
    -------
    list of Trial
        The joint angles of every trial from its start, and its outcome.
    """
    batch = agent.batch
    if not 0 <= lane < batch:
        raise ValueError(f"lane must be in [0, {batch}), got {lane}")
    sim = BatchSim(scene, batch, control)
    sampler = StartSampler(sim, [evaluation_rng(seed, k) for k in range(batch)])
    sampler.reset(np.arange(batch))
    active = np.zeros(batch, dtype=bool)
    active[lane] = trials > 0
    out: list[Trial] = []
    path = [sim.q[lane].copy()]

    def on_transition(result: StepResult, stepped: np.ndarray) -> None:
        if not (result.terminated[lane] or result.truncated[lane]):
            path.append(sim.q[lane].copy())
            return
        # the lane stands at its next start; the trial ended in sim.end_q
        path.append(sim.end_q[lane].copy())
        out.append(Trial(np.array(path), EVENT_NAMES[int(result.event[lane])]))
        path[:] = [sim.q[lane].copy()]

    saved = agent.rng.copy()
    try:
        step_loop(
            sim,
            sampler,
            agent,
            active,
            np.zeros(batch, dtype=np.int64),
            np.zeros((batch, 7)),
            trials,
            greedy=True,
            on_transition=on_transition,
        )
    finally:
        agent.rng[...] = saved
    return out
