"""Greedy trials of saved agents, recorded for replays (``armrl view``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Trial:
    """One recorded trial: joint angles ``(T + 1, n)`` from the start, and how it ended."""

    q: np.ndarray
    event: str


def record_trials(
    scene, agent, control: str, trials: int, seed: int = 0, lane: int = 0
) -> list[Trial]:
    """Run the greedy policy of one lane of saved agents from random starts.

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
    from armrl.sim.batch import EVENT_NAMES, BatchSim, StartSampler

    batch = agent.batch
    if not 0 <= lane < batch:
        raise ValueError(f"lane must be in [0, {batch}), got {lane}")
    sim = BatchSim(scene, batch, control)
    sampler = StartSampler(sim, [np.random.default_rng([seed, k]) for k in range(batch)])
    sampler.reset(np.arange(batch))
    active = np.zeros(batch, dtype=bool)
    active[lane] = True
    saved = agent.rng.copy()
    out = []
    try:
        for _ in range(trials):
            path = [sim.q[lane].copy()]
            while True:
                result = sim.step(agent.act(sim.observation(), greedy=True, active=active))
                path.append(sim.q[lane].copy())
                if result.terminated[lane] or result.truncated[lane]:
                    out.append(Trial(np.array(path), EVENT_NAMES[int(result.event[lane])]))
                    break
            sampler.reset(np.array([lane]))
    finally:
        agent.rng[...] = saved
    return out
