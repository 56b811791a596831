"""What the two learners share: their common settings, lanes, tile coder and saving.

Every lane is the paper's sequential on-line algorithm with its own random stream
(:mod:`armrl.learn.streams`); the kernels loop over lanes inside numba, so one call
moves the batch and a lane's numbers do not depend on the lanes beside it.  Step sizes
are per output: a CMAC with ``T`` tilings moves each active weight by ``alpha / T * ...``
so that its output moves by ``alpha * ...``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba.extending import overload

from armrl.config import field
from armrl.jit import kernel
from armrl.learn.streams import seed_streams
from armrl.learn.tiles import CMACConfig, TileCoder
from armrl.learn.traces import TraceQueue


@dataclass(frozen=True)
class LearnerConfig:
    """The settings both learners have (Table 1's gamma and lambda, section 3's queue)."""

    kind: str = field("ahc", choices=("ahc", "q"), doc="ahc (AHC-Williams) or q (Q-learning)")
    gamma: float = field(0.95, ge=0.0, le=1.0, doc="discount factor, Eq. 1 and 5")
    lam: float = field(0.5, ge=0.0, le=1.0, doc="trace decay lambda")
    queue: int = field(5, ge=1, le=100, doc="states kept in the eligibility queue")
    cmac: CMACConfig = field(CMACConfig())


class Learner(ABC):
    """A batch of ``B`` lanes of one learner on CMACs over an arm's state.

    Parameters
    ----------
    config
        The learner's settings.
    lower, upper
        Joint limits of the arm ``(n,)``: the angle range the tile coder covers.
    seeds
        One seed per lane ``(B,)``.

    Attributes
    ----------
    coder
        The tile coder over ``[theta_1, dtheta_1, ..., theta_n, dtheta_n]``.
    rng
        ``(B,)`` uint64: each lane's random stream.
    idx, idx_next
        ``(B, T)`` int64: the active cells of the state acted in and of the next state.
    weights
        The CMAC tables, ``(B, ...)``: laid out by each learner.
    queue
        The eligibility queue.
    action
        ``(B, n)``: the last actions.
    lanes
        The learner as its kernels take it (a named tuple of its arrays and constants).
    """

    kind = ""

    def __init__(
        self,
        config: LearnerConfig,
        lower: np.ndarray,
        upper: np.ndarray,
        seeds: np.ndarray,
        continuous: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.lower, self.upper = np.asarray(lower), np.asarray(upper)
        self.continuous = (
            np.zeros(len(lower), dtype=bool) if continuous is None else np.asarray(continuous)
        )
        self.seeds = np.asarray(seeds)
        self.n = len(lower)
        self.batch = len(seeds)
        self.coder = TileCoder.for_arm(lower, upper, config.cmac, self.continuous)
        self.tip_inputs = self.coder.tip_inputs
        self.rng = seed_streams(np.asarray(seeds))
        self.idx = np.zeros((self.batch, self.coder.tilings), dtype=np.int64)
        self.idx_next = np.zeros_like(self.idx)
        self.action = np.zeros((self.batch, self.n))
        self.weights = np.zeros(0)
        self.queue: TraceQueue

    def mask(self, active: np.ndarray | None) -> np.ndarray:
        """``active`` as a ``(B,)`` bool array; every lane when it is None."""
        if active is None:
            return np.ones(self.batch, dtype=bool)
        return np.asarray(active, dtype=bool)

    def act(
        self, obs: np.ndarray, greedy: bool = False, active: np.ndarray | None = None
    ) -> np.ndarray:
        """Each lane's action ``(B, n)`` in the states ``obs`` ``(B, 2n)``: explored (Eq. 3's
        Gaussian, Eq. 6's Boltzmann choice) or, when ``greedy``, the best.

        Lanes where ``active`` is false draw nothing and keep their random stream.
        """
        self.coder.indices(obs, self.idx)
        act_batch(self.lanes, greedy, self.mask(active), self.action)
        return self.action.copy()

    def learn(
        self,
        obs_next: np.ndarray,
        reward: np.ndarray,
        terminal: np.ndarray,
        done: np.ndarray,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Learn from the transition that followed :meth:`act` (no bootstrap after a
        ``terminal`` state; the trace queue is emptied when a trial is ``done``).

        Returns
        -------
        numpy.ndarray
            The TD errors of the active lanes: ``(B,)`` for AHC, ``(B, n)`` for Q.
        """
        self.coder.indices(obs_next, self.idx_next)
        learn_batch(
            self.lanes,
            np.asarray(reward, float),
            np.asarray(terminal, bool),
            np.asarray(done, bool),
            self.mask(active),
        )
        return self.lanes.td_error.copy()

    def value(self, obs: np.ndarray) -> np.ndarray:
        """Each lane's state value ``(B,)`` in the states ``obs`` ``(B, 2n)``: the critic
        ``V(x)`` (AHC) or ``max_l Q_j(x, l)`` averaged over joints (Q)."""
        idx = self.coder.indices(obs)
        out = np.empty(self.batch, dtype=self.value_dtype)
        values_batch(self.lanes, idx, out)
        return out

    @property
    def value_dtype(self) -> np.dtype:
        """The precision of :meth:`value`."""
        return np.dtype(np.float64)

    def fill(self) -> np.ndarray:
        """How full each tiling's block of weights is: ``(B, T)``, the share of its weights
        that learning has moved (:meth:`touched`), to size hashed tables by what the task
        visits (docs/learning.md)."""
        return np.add.reduceat(self.touched(), self.coder.base, axis=1) / self.coder.blocks

    def touched(self) -> np.ndarray:
        """``(B, size)`` bool: the CMAC cells where some weight has moved from the lane's
        :meth:`initial_weights` (a lane's weights hold the cells on their axis 1)."""
        others = tuple(k for k in range(self.weights.ndim - 1) if k != 1)
        return np.stack(
            [
                (self.weights[lane] != self.initial_weights(int(seed))).any(axis=others)
                for lane, seed in enumerate(self.seeds)
            ]
        )

    @abstractmethod
    def initial_weights(self, seed: int) -> np.ndarray:
        """The weights one lane of seed ``seed`` starts from, as ``weights[lane]``."""

    @property
    def memory_bytes(self) -> int:
        """Bytes of one lane's learner: weight tables plus eligibility queue."""
        return int(self.weights[0].nbytes + self.queue.nbytes)

    def state(self) -> dict[str, np.ndarray]:
        """Everything that defines the learners, as arrays (for ``.npz`` files)."""
        return {"weights": self.weights, "rng": self.rng, **self.queue.arrays()}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state` (shapes must match)."""
        for name, target in self.state().items():
            value = np.asarray(state[name])
            if value.shape != target.shape:
                raise ValueError(f"{name}: shape {value.shape} does not match {target.shape}")
            target[...] = value


# -- the learners' per-lane kernels, by the type of their lanes --------------------------------
LANE_KERNELS: dict[type, tuple[Callable, Callable, Callable]] = {}


def register(lanes_type: type, act_lane, learn_lane, value_lane) -> None:
    """Plug a learner into the batch kernels below: its per-lane kernels, for lanes of
    ``lanes_type`` (the fused training loop, :mod:`armrl.train.fused`, inlines them
    through an entry point of its own per learner).

    ``act_lane(lanes, b, greedy, out)`` acts at the cells ``lanes.idx[b]`` and writes the
    action to ``out[b]``; ``learn_lane(lanes, b, reward, terminal, done)`` learns from
    the transition to the cells ``lanes.idx_next[b]``; ``value_lane(lanes, idx, b)`` is
    the state value at the cells ``idx[b]``.  numba resolves :func:`lane_act`,
    :func:`lane_learn` and :func:`lane_value` to them when it compiles a caller.
    """
    LANE_KERNELS[lanes_type] = (act_lane.py_func, learn_lane.py_func, value_lane.py_func)


def _resolve(lanes, which: int):
    """The registered kernel ``which`` for the numba type ``lanes`` (None: no such learner)."""
    kernels = LANE_KERNELS.get(getattr(lanes, "instance_class", None))
    return None if kernels is None else kernels[which]


def lane_act(lanes, b, greedy, out):  # pragma: no cover
    """Lane ``b`` acts (see :func:`register`); only callable from compiled code."""
    raise TypeError("lane_act is resolved when a kernel is compiled")


def lane_learn(lanes, b, reward, terminal, done):  # pragma: no cover
    """Lane ``b`` learns (see :func:`register`); only callable from compiled code."""
    raise TypeError("lane_learn is resolved when a kernel is compiled")


def lane_value(lanes, idx, b):  # pragma: no cover
    """Lane ``b``'s state value (see :func:`register`); only callable from compiled code."""
    raise TypeError("lane_value is resolved when a kernel is compiled")


@overload(lane_act)
def _lane_act(lanes, b, greedy, out):
    return _resolve(lanes, 0)


@overload(lane_learn)
def _lane_learn(lanes, b, reward, terminal, done):
    return _resolve(lanes, 1)


@overload(lane_value)
def _lane_value(lanes, idx, b):
    return _resolve(lanes, 2)


@kernel
def act_batch(lanes, greedy, active, out):  # pragma: no cover
    """:func:`lane_act` for every active lane."""
    for b in range(lanes.weights.shape[0]):
        if active[b]:
            lane_act(lanes, b, greedy, out)


@kernel
def learn_batch(lanes, reward, terminal, done, active):  # pragma: no cover
    """:func:`lane_learn` for every active lane."""
    for b in range(lanes.weights.shape[0]):
        if active[b]:
            lane_learn(lanes, b, reward[b], terminal[b], done[b])


@kernel
def values_batch(lanes, idx, out):  # pragma: no cover
    """:func:`lane_value` of every lane at the cells ``idx``: ``out`` ``(B,)``."""
    for b in range(lanes.weights.shape[0]):
        out[b] = lane_value(lanes, idx, b)
