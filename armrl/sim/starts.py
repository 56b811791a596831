"""Random collision-free start states, drawn per lane (section 3: "the robot starting at a
random position in the workspace")."""

from __future__ import annotations

import numpy as np

from armrl.errors import SceneError
from armrl.sim.batch import BatchSim

SCREEN_BAND = 1e-4  # m: start screening leaves cases this close to a boundary to the reference


def valid_starts(sim: BatchSim, q: np.ndarray) -> np.ndarray:
    """Which configurations ``q`` ``(K, n)`` are valid starts: clear of the obstacles (coal,
    :attr:`BatchSim.checker`) and with the end effector farther than twice the goal
    tolerance from the destination (:meth:`armrl.model.arm.Arm.end_effector`).

    With the numba backend the planar model answers first
    (:func:`armrl.sim.kernels.screen_starts`) and the reference checks run only on
    configurations within ``SCREEN_BAND`` of contact or of the distance limit; the planar
    distances agree with coal's to 2.5e-6 m and its end effector with Pinocchio's to
    1e-12 m (``tests/test_planar.py``), so the answers are the reference's, 15 times
    faster.
    """
    q = np.ascontiguousarray(q, dtype=float)
    if sim.stepper is not None:
        far = 2 * sim.scene.config.goal.tolerance
        ok, unsure = sim.stepper.screen_starts(q, sim.scene.goal, far, SCREEN_BAND)
        if unsure.any():
            ok[unsure] = valid_starts_reference(sim, q[unsure])
        return ok
    return valid_starts_reference(sim, q)


def valid_starts_reference(sim: BatchSim, q: np.ndarray) -> np.ndarray:
    """:func:`valid_starts` by coal's checks and Pinocchio's end effector alone."""
    far = 2 * sim.scene.config.goal.tolerance
    near = np.linalg.norm(sim.arm.end_effector(q) - sim.scene.goal, axis=1)
    return ~sim.checker.any_collision(q) & (near > far)


def sample_starts(sim: BatchSim, rng: np.random.Generator, count: int) -> np.ndarray:
    """Draw ``count`` random collision-free configurations ``(count, n)`` from ``rng``.

    Angles are uniform within the joint limits less ``sim.start_margin`` (over the whole
    circle for a joint without limits); a draw is
    rejected if the arm touches an obstacle or its end effector already lies within
    twice the goal tolerance of the destination.

    Raises
    ------
    armrl.SceneError
        If 1000 rounds of draws find too few such configurations.
    """
    arm, cfg = sim.arm, sim.scene.config
    margin = np.where(arm.continuous, 0.0, cfg.sim.start_margin)  # no limit to keep off
    lo, hi = arm.lower + margin, arm.upper - margin
    out = np.empty((0, sim.n))
    for _ in range(1000):
        q = rng.uniform(lo, hi, size=(max(2 * count, 16), sim.n))
        ok = valid_starts(sim, q)
        out = np.concatenate([out, q[ok]])
        if len(out) >= count:
            return out[:count]
    raise SceneError(
        f"{sim.scene.path or 'scene'}: could not find collision-free start configurations "
        "away from the destination: do the obstacles fill the workspace?"
    )


class StartSampler:
    """Random starts for every lane, each lane drawing from its own generator.

    Starts are drawn in blocks per lane, so a lane's sequence of starts depends
    only on its own generator, never on the other lanes.

    Parameters
    ----------
    sim
        The batch the starts are for.
    rngs
        One generator per lane.
    block
        Starts drawn at once for a lane whose buffer ran out.
    """

    def __init__(self, sim: BatchSim, rngs: list[np.random.Generator], block: int = 64) -> None:
        if len(rngs) != sim.batch:
            raise ValueError(f"need {sim.batch} generators, got {len(rngs)}")
        self.sim, self.rngs, self.block = sim, rngs, block
        self._buf = np.zeros((sim.batch, block, sim.n))
        self._pos = np.full(sim.batch, block)

    def reset(self, lanes: np.ndarray) -> None:
        """Put the lanes (indices) at new random starts, at rest."""
        lanes = np.asarray(lanes, dtype=np.int64)
        for lane in lanes[self._pos[lanes] >= self.block]:  # rare: one refill per block trials
            self._buf[lane] = sample_starts(self.sim, self.rngs[lane], self.block)
            self._pos[lane] = 0
        self.sim.set_state(lanes, self._buf[lanes, self._pos[lanes]])
        self._pos[lanes] += 1

    def reseed(self, lane: int, rng: np.random.Generator) -> None:
        """Give ``lane`` a new generator: its next start is the new generator's first."""
        self.rngs[lane] = rng
        self._pos[lane] = self.block

    def buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """``(starts, position)``: the drawn starts ``(B, block, n)`` and each lane's next
        unused one ``(B,)``, shared, not copied.  The kernels of :mod:`armrl.train.fused` take
        starts from them exactly as :meth:`reset` does and leave the refills to it."""
        return self._buf, self._pos

    def state(self) -> dict[str, np.ndarray]:
        """The buffers, for checkpoints."""
        return {"buf": self._buf.copy(), "pos": self._pos.copy()}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state`."""
        self._buf[...] = state["buf"]
        self._pos[...] = state["pos"]
