"""Q-learning with Boltzmann exploration (section 2.2, Eq. 5-6), with eligibility traces.

One CMAC per action per joint, ``11 n`` per lane for the paper's action sets; each joint
picks its own action.  The per-lane kernels here are the whole algorithm: :func:`act_lane`
chooses by Eq. 6, :func:`learn_lane` applies Eq. 5 to the chosen action and, through the
trace queue, to the pairs before it, :func:`value_lane` reads the state value.  The batch
kernels and the compiled training loop (:mod:`armrl.train.fused`) call them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from armrl.config import field
from armrl.errors import ConfigError
from armrl.jit import kernel
from armrl.learn.base import Learner, LearnerConfig, register
from armrl.learn.streams import uniform
from armrl.learn.traces import TraceQueue, push

Q_POS_ACTIONS = (-0.4, -0.2, -0.1, -0.05, -0.025, 0.0, 0.025, 0.05, 0.1, 0.2, 0.4)  # rad
Q_TOR_ACTIONS = (-10.0, -5.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 5.0, 10.0)  # Nm


@dataclass(frozen=True)
class QConfig(LearnerConfig):
    """Table 1's settings of Q-POS and Q-TOR."""

    kind: str = field("q", choices=("q",), doc="q (Q-learning)")
    beta: float = field(0.5, ge=0.0, doc="step size, Eq. 5")
    actions: tuple[float, ...] = field((), doc="discrete actions per joint")
    temperature: float = field(0.01, gt=0.0, doc="Boltzmann temperature, Eq. 6")
    q_init: tuple[float, float] = field((0.0, 0.1), doc="range of random initial Q values")

    def __post_init__(self) -> None:
        """Checks between fields, as :class:`~armrl.errors.ConfigError` naming the key."""
        if not self.actions:
            raise ConfigError("actions: a Q agent (kind = 'q') needs a non-empty action set")
        if self.q_init[0] > self.q_init[1]:
            raise ConfigError(f"q_init: low must not exceed high, got {list(self.q_init)}")


class QLanes(NamedTuple):
    """A :class:`QAgent` as the kernels take it, its arrays shared, not copied."""

    weights: np.ndarray  # (B, n, size, A): Q_j(x, l)
    idx: np.ndarray  # (B, T) int64: cells of the state acted in
    idx_next: np.ndarray  # (B, T) int64: cells of the next state
    choice: np.ndarray  # (B, n) int64: each joint's action index
    chosen: np.ndarray  # (B, n): Q_j(x, a_j) of the choice
    rng: np.ndarray  # (B,) uint64
    actions: np.ndarray  # (A,): the action values
    queue_idx: np.ndarray  # (B, K, T) int64
    queue_choice: np.ndarray  # (B, K, n) int64: each queued step's choices
    queue_len: np.ndarray  # (B,) int64
    td_error: np.ndarray  # (B, n): the last TD errors
    row: np.ndarray  # (A,) scratch: Q_j(x, l) of one joint
    prob: np.ndarray  # (A,) scratch: Boltzmann weights
    temperature: float
    beta: float  # per weight: beta / T
    gamma: float
    lam: float
    n_joints: float  # n, in the weights' precision (for the state value)


@kernel(inline="always")
def _row(w, b, j, idx_b, out):  # pragma: no cover
    """``out[l] = Q_j(x, l)`` of lane ``b`` at the cells ``idx_b`` (float64 sums)."""
    for act in range(out.shape[0]):
        out[act] = 0.0
    for t in range(idx_b.shape[0]):
        for act in range(out.shape[0]):
            out[act] += w[b, j, idx_b[t], act]


@kernel(inline="always")
def _row_max(row):  # pragma: no cover
    """``row.max()`` of a 1-D float array (the first NaN if any), written out: no NRT."""
    best = row[0]
    if best != best:
        return best
    for k in range(1, row.shape[0]):
        v = row[k]
        if v != v:
            return v
        if v > best:
            best = v
    return best


@kernel(inline="always")
def act_lane(lanes, b, greedy, out):  # pragma: no cover
    """Boltzmann (Eq. 6) or greedy choice of every joint of lane ``b`` at the cells
    ``lanes.idx[b]``; the action values go to ``out[b]``."""
    w, row, prob = lanes.weights, lanes.row, lanes.prob
    count = w.shape[3]
    for j in range(w.shape[1]):
        _row(w, b, j, lanes.idx[b], row)
        best = 0
        for act in range(1, count):
            if row[act] > row[best]:
                best = act
        pick = best
        if not greedy:
            total = 0.0
            for act in range(count):
                prob[act] = np.exp((row[act] - row[best]) / lanes.temperature)
                total += prob[act]
            u = uniform(lanes.rng, b) * total
            pick = count - 1
            acc = 0.0
            for act in range(count):
                acc += prob[act]
                if u < acc:
                    pick = act
                    break
        lanes.choice[b, j] = pick
        lanes.chosen[b, j] = row[pick]
        out[b, j] = lanes.actions[pick]


@kernel(inline="always")
def learn_lane(lanes, b, reward, terminal, done):  # pragma: no cover
    """Eq. 5 with the trace queue for lane ``b`` (see :meth:`QAgent.learn`); ``reward``,
    ``terminal`` and ``done`` are the lane's.  The TD errors go to ``lanes.td_error[b]``."""
    w, row, delta = lanes.weights, lanes.row, lanes.td_error
    queue_idx, queue_choice, queue_len = lanes.queue_idx, lanes.queue_choice, lanes.queue_len
    n = w.shape[1]
    tilings = queue_idx.shape[2]
    for j in range(n):
        best = 0.0
        if not terminal:
            _row(w, b, j, lanes.idx_next[b], row)
            best = _row_max(row)
        delta[b, j] = reward + lanes.gamma * best - lanes.chosen[b, j]
    push(queue_idx, queue_choice, queue_len, lanes.idx, b)
    for j in range(n):
        queue_choice[b, 0, j] = lanes.choice[b, j]
    decay = 1.0
    for k in range(queue_len[b]):
        for j in range(n):
            d = lanes.beta * decay * delta[b, j]
            a = queue_choice[b, k, j]
            for t in range(tilings):
                w[b, j, queue_idx[b, k, t], a] += d
        decay *= lanes.lam
    if done:
        queue_len[b] = 0


@kernel(inline="always")
def value_lane(lanes, idx, b):  # pragma: no cover
    """``max_l Q_j(x, l)`` averaged over joints for lane ``b`` at the cells ``idx[b]``.

    Computed in the weights' precision, in numpy's order: each ``Q_j(x, l)`` summed over
    the tilings in turn, the joints' maxima summed in turn and divided by ``n``, so that
    it equals ``QAgent.q_values(obs).max(axis=2).mean(axis=1)`` bit for bit (NaN too).
    """
    w = lanes.weights
    n, count, tilings = w.shape[1], w.shape[3], idx.shape[1]
    total = w[b, 0, idx[b, 0], 0]
    for j in range(n):
        best = w[b, j, idx[b, 0], 0]
        for act in range(count):
            s = w[b, j, idx[b, 0], act]
            for t in range(1, tilings):
                s += w[b, j, idx[b, t], act]
            if act == 0 or s > best or s != s:
                best = s
        total = best if j == 0 else total + best
    return total / lanes.n_joints


register(QLanes, act_lane, learn_lane, value_lane)


class QAgent(Learner):
    """Q-learning with Boltzmann exploration; discrete actions (Q-POS, Q-TOR).

    Weights ``(B, n, size, A)``: for joint ``j`` and action ``l`` the CMAC
    ``Q_j(x, l)``, initialised at random in ``q_init`` (Table 1, note b).  Each
    joint draws its action from the Boltzmann distribution of Eq. 6 over its own
    ``A`` values, with temperature ``tau``: ``P(l | x) = exp(Q_j(x, l) / tau) /
    sum_m exp(Q_j(x, m) / tau)``; the paper writes ``tau = 1``.

    :meth:`learn` applies Eq. 5 to every joint's chosen action and the queued pairs
    before it: ``delta_j = r + gamma * max_l Q_j(y, l) - Q_j(x, a_j)`` (no bootstrap after
    a terminal state); the pair ``k`` steps back moves by ``beta * lambda^k * delta_j``.

    Traces are not cut after exploratory actions (the paper updates "the
    preceding state-action pairs" without exception): this is the naive Q(lambda).
    """

    kind = "q"

    def __init__(
        self,
        config: QConfig,
        lower: np.ndarray,
        upper: np.ndarray,
        seeds: np.ndarray,
        continuous: np.ndarray | None = None,
    ) -> None:
        super().__init__(config, lower, upper, seeds, continuous)
        self.actions = np.asarray(config.actions, dtype=float)
        n, size, count, b = self.n, self.coder.size, len(self.actions), self.batch
        self.weights = np.empty((b, n, size, count), dtype=config.cmac.dtype)
        for lane, seed in enumerate(np.asarray(seeds)):
            self.weights[lane] = self.initial_weights(int(seed))
        self.queue = TraceQueue(b, config.queue, self.coder.tilings, n, np.int64)
        self.lanes = QLanes(
            self.weights,
            self.idx,
            self.idx_next,
            np.zeros((b, n), dtype=np.int64),
            np.zeros((b, n)),
            self.rng,
            self.actions,
            self.queue.idx,
            self.queue.extra,
            self.queue.length,
            np.zeros((b, n)),
            np.empty(count),
            np.empty(count),
            config.temperature,
            self.step_size,
            config.gamma,
            config.lam,
            self.weights.dtype.type(n),
        )

    def initial_weights(self, seed: int) -> np.ndarray:
        """The weights ``(n, size, A)`` a lane of seed ``seed`` starts from: uniform in
        ``q_init``, divided among the tilings."""
        lo, hi = self.config.q_init
        init = np.random.default_rng([seed, 1]).uniform(lo, hi, self.weights.shape[1:])
        return (init / self.coder.tilings).astype(self.weights.dtype)

    @property
    def step_size(self) -> float:
        """``beta`` per weight: Table 1's value divided by the number of tilings."""
        return self.config.beta / self.coder.tilings

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``Q_j(x, l)`` for states ``(B, d)``: ``(B, n, A)``."""
        idx = self.coder.indices(obs)
        return self.weights[np.arange(self.batch)[:, None], :, idx].sum(axis=1)

    @property
    def value_dtype(self) -> np.dtype:
        """:meth:`value` is in the weights' precision:
        ``q_values(obs).max(axis=2).mean(axis=1)`` computed without numpy's temporaries
        (:func:`value_lane`, equal bit for bit)."""
        return self.weights.dtype

    def lane_values(self, obs: np.ndarray, lane: int) -> np.ndarray:
        """Lane ``lane``'s state value, ``max_l Q_j(x, l)`` averaged over joints, in many
        states ``obs`` ``(K, 2n)``: ``(K,)``, in the weights' precision."""
        idx = self.coder.indices(obs)
        return self.weights[lane][:, idx].sum(axis=2).max(axis=2).mean(axis=0)
