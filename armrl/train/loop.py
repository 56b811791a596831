"""The reference training and evaluation loop, one control step per Python iteration.

:func:`step_loop` is the loop every caller shares: training and evaluation (through
:func:`armrl.train.trainer.run_lanes`, which runs the compiled
:func:`armrl.train.fused.run_lanes` instead where it applies, bit for bit the same),
report rollouts, viewer recordings and the bench.  Its ``on_transition`` hook sees
every step, for callers that record trajectories.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from armrl.jit import kernel
from armrl.sim import (
    BLOWUP,
    COLLISION,
    GOAL,
    JOINT_LIMIT,
    TIMEOUT,
    BatchSim,
    StartSampler,
    StepResult,
)

# counts[:, k] of a cycle, as tally keeps them
STEPS, SUCCESSES, COLLISIONS, JOINT_LIMITS, TIMEOUTS, BLOWUPS, COLLISION_REWARD = range(7)


@kernel(inline="always")
def tally_lane(b, event, reward, done, trials, counts):  # pragma: no cover
    """Add one control step of lane ``b`` (its ``event``, ``reward`` and whether the trial
    ended) to the cycle counters ``counts`` ``(B, 7)`` and ``trials`` ``(B,)``."""
    counts[b, STEPS] += 1
    if done:
        trials[b] += 1
        if event == GOAL:
            counts[b, SUCCESSES] += 1
        elif event == COLLISION or event == JOINT_LIMIT:
            counts[b, COLLISIONS if event == COLLISION else JOINT_LIMITS] += 1
            counts[b, COLLISION_REWARD] += reward
        elif event == TIMEOUT:
            counts[b, TIMEOUTS] += 1
        elif event == BLOWUP:
            counts[b, BLOWUPS] += 1


@kernel
def tally(event, reward, active, done, trials, counts):  # pragma: no cover
    """Add one control step of every active lane to its cycle counters.

    ``counts[:, k]`` by the columns above: steps, successes, collisions, joint limits,
    time-outs, blow-ups and the sum of collision rewards.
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
    on_transition: Callable[[StepResult, np.ndarray], None] | None = None,
) -> None:
    """Run the active lanes until each has ended ``target`` trials, one control step per
    iteration in Python: the reference of :func:`armrl.train.fused.run_lanes` (same
    arguments), and the loop for other backends and agents.

    Per step: the active lanes act and are stepped (the others keep their state), learn (when
    ``v_start`` is given: training) and are tallied, lanes that have ended ``target``
    trials stop, and the others whose trial ended get a new start (where training adds
    the critic's value to ``v_start``).  ``on_step(trials, successes)`` hears the
    totals after every ``every`` steps (or as many as it answered last time, see
    :func:`next_call`) and after the last.

    ``on_transition(result, stepped)``, if given, is called after every step (and after
    the restarts it caused) with the step's :class:`~armrl.sim.batch.StepResult` and the
    lanes that took it ``(B,)``: a lane whose trial ended then stands at its next start
    and :attr:`~armrl.sim.batch.BatchSim.end_q` holds the state the trial ended in.
    """
    learn = v_start is not None
    until = next_call(None, every)  # steps until the next call of on_step
    while active.any():
        action = agent.act(observe(sim, agent), greedy=greedy, active=active)
        result = sim.step(action, active)
        done = result.terminated | result.truncated
        if learn:
            agent.learn(observe(sim, agent), result.reward, result.terminated, done, active)
        tally(result.event, result.reward, active, done, trials, counts)
        stepped = active.copy() if on_transition is not None else active
        active &= trials < target
        restart = np.flatnonzero(done & active)
        if restart.size:
            sampler.reset(restart)
            if learn:
                v_start[restart] += agent.value(observe(sim, agent))[restart]
        if on_transition is not None:
            on_transition(result, stepped)
        until -= 1
        if on_step is not None and (until == 0 or not active.any()):
            until = next_call(on_step(int(trials.sum()), int(counts[:, SUCCESSES].sum())), every)


def observe(sim: BatchSim, agent) -> np.ndarray:
    """What ``agent`` acts on: the paper's state ``(B, 2n)``, followed by the tip's offset
    from the destination for an agent whose ``tip_inputs`` is true (a learner whose CMAC
    has a ``tip`` group); agents without the attribute get the paper's state."""
    return sim.observation(getattr(agent, "tip_inputs", False))


def next_call(answer, every: int) -> int:
    """Control steps until the next ``on_step`` call: the callback's answer if it is a
    positive integer (it asked), else ``every``."""
    if isinstance(answer, (int, np.integer)) and not isinstance(answer, bool) and answer >= 1:
        return int(answer)
    return max(int(every), 1)
