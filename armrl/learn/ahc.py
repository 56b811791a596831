"""The Adaptive Heuristic Critic with Williams' Gaussian actor (section 2.1, Eq. 1-4).

``1 + 2n`` CMACs per lane: the critic ``V`` and, for each joint, the mean ``mu_j`` and the
deviation ``sigma_j`` of its Gaussian action.  The per-lane kernels here are the whole
algorithm: :func:`act_lane` draws the action, :func:`learn_lane` computes the TD error
(Eq. 1) and moves the critic (Eq. 2) and the actor (Eq. 3, 4) for every queued state,
:func:`value_lane` reads the critic.  The batch kernels and the compiled training loop
(:mod:`armrl.train.fused`) call them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from armrl.config import field
from armrl.errors import ConfigError
from armrl.jit import kernel
from armrl.learn.base import Learner, LearnerConfig, register
from armrl.learn.streams import normal
from armrl.learn.traces import TraceQueue, push


@dataclass(frozen=True)
class AHCConfig(LearnerConfig):
    """Table 1's settings of AHC-POS and AHC-TOR."""

    kind: str = field("ahc", choices=("ahc",), doc="ahc (AHC-Williams)")
    alpha: float = field(0.1, ge=0.0, doc="critic step size, Eq. 2")
    beta: float = field(0.005, ge=0.0, doc="actor step size, Eq. 4")
    sigma_start: float = field(0.1, gt=0.0, doc="initial sigma")
    sigma_min: float | None = field(None, gt=0.0, doc="sigma floor (default sigma_start/100)")
    sigma_max: float | None = field(None, gt=0.0, doc="sigma cap (default sigma_start)")

    def __post_init__(self) -> None:
        """Checks between fields, as :class:`~armrl.errors.ConfigError` naming the key."""
        lo, hi = self.sigma_bounds
        if lo > hi:
            key = "sigma_min" if self.sigma_min is not None else "sigma_max"
            raise ConfigError(
                f"{key}: the sigma floor {lo:g} exceeds the cap {hi:g} (sigma_min defaults to "
                "sigma_start / 100, sigma_max to sigma_start)"
            )

    @property
    def sigma_bounds(self) -> tuple[float, float]:
        """The ``[floor, cap]`` interval that sigma is kept in."""
        lo = self.sigma_min if self.sigma_min is not None else self.sigma_start / 100
        hi = self.sigma_max if self.sigma_max is not None else self.sigma_start
        return lo, hi


class AHCLanes(NamedTuple):
    """An :class:`AHCAgent` as the kernels take it, its arrays shared, not copied."""

    weights: np.ndarray  # (B, 1 + 2n, size): V, mu_1..mu_n, sigma_1..sigma_n
    idx: np.ndarray  # (B, T) int64: cells of the state acted in
    idx_next: np.ndarray  # (B, T) int64: cells of the next state
    value: np.ndarray  # (B,): V(x_t)
    action: np.ndarray  # (B, n): a_t
    mu: np.ndarray  # (B, n)
    sigma: np.ndarray  # (B, n): within the bounds
    side: np.ndarray  # (B, n): -1 sigma at its floor, +1 at its cap, else 0
    rng: np.ndarray  # (B,) uint64
    queue_idx: np.ndarray  # (B, K, T) int64
    queue_extra: np.ndarray  # (B, K, 3n): e_mu, e_sigma, side of each queued step
    queue_len: np.ndarray  # (B,) int64
    td_error: np.ndarray  # (B,): the last TD errors (Eq. 1)
    sigma_lo: float
    sigma_hi: float
    alpha: float  # per weight: alpha / T
    beta: float  # per weight: beta / T
    gamma: float
    lam: float


@kernel(inline="always")
def act_lane(lanes, b, greedy, out):  # pragma: no cover
    """Lane ``b``'s critic value, Gaussian parameters and action at the cells
    ``lanes.idx[b]``: ``a_j ~ N(mu_j(x), sigma_j(x))`` (``mu_j`` when ``greedy``), written to
    ``lanes.action[b]`` and ``out[b]``."""
    w, idx, rng = lanes.weights, lanes.idx, lanes.rng
    lo, hi = lanes.sigma_lo, lanes.sigma_hi
    n = lanes.action.shape[1]
    lanes.value[b] = value_lane(lanes, idx, b)
    for j in range(n):
        m = 0.0
        sg = 0.0
        for t in range(idx.shape[1]):
            m += w[b, 1 + j, idx[b, t]]
            sg += w[b, 1 + n + j, idx[b, t]]
        lanes.side[b, j] = -1.0 if sg < lo else (1.0 if sg > hi else 0.0)
        sg = min(max(sg, lo), hi)
        lanes.mu[b, j] = m
        lanes.sigma[b, j] = sg
        a = m if greedy else m + sg * normal(rng, b)
        lanes.action[b, j] = a
        out[b, j] = a


@kernel(inline="always")
def learn_lane(lanes, b, reward, terminal, done):  # pragma: no cover
    """Eq. 1-4 for lane ``b`` with its trace queue (see :meth:`AHCAgent.learn`); ``reward``,
    ``terminal`` and ``done`` are the lane's.  The TD error goes to ``lanes.td_error[b]``."""
    w, mu, sigma = lanes.weights, lanes.mu, lanes.sigma
    queue_idx, queue_extra, queue_len = lanes.queue_idx, lanes.queue_extra, lanes.queue_len
    alpha, beta, lam = lanes.alpha, lanes.beta, lanes.lam
    n = lanes.action.shape[1]
    tilings = queue_idx.shape[2]
    v_next = 0.0
    if not terminal:
        v_next = value_lane(lanes, lanes.idx_next, b)
    eps = reward + lanes.gamma * v_next - lanes.value[b]  # Eq. 1
    lanes.td_error[b] = eps
    push(queue_idx, queue_extra, queue_len, lanes.idx, b)
    for j in range(n):  # Eq. 3: characteristic eligibilities
        d = lanes.action[b, j] - mu[b, j]
        s2 = sigma[b, j] * sigma[b, j]
        queue_extra[b, 0, j] = d / s2
        queue_extra[b, 0, n + j] = (d * d - s2) / (s2 * sigma[b, j])
        queue_extra[b, 0, 2 * n + j] = lanes.side[b, j]
    decay = 1.0
    for k in range(queue_len[b]):
        dv = alpha * eps * decay  # Eq. 2
        for t in range(tilings):
            w[b, 0, queue_idx[b, k, t]] += dv
        for j in range(n):  # Eq. 4
            dmu = beta * eps * decay * queue_extra[b, k, j]
            dsg = beta * eps * decay * queue_extra[b, k, n + j]
            sd = queue_extra[b, k, 2 * n + j]
            if (sd < 0.0 and dsg < 0.0) or (sd > 0.0 and dsg > 0.0):
                dsg = 0.0  # sigma held at its bound: do not push it further out
            for t in range(tilings):
                w[b, 1 + j, queue_idx[b, k, t]] += dmu
                w[b, 1 + n + j, queue_idx[b, k, t]] += dsg
        decay *= lam
    if done:
        queue_len[b] = 0


@kernel(inline="always")
def value_lane(lanes, idx, b):  # pragma: no cover
    """The critic ``V(x)`` of lane ``b`` at the cells ``idx[b]`` (a float64 sum)."""
    w = lanes.weights
    s = 0.0
    for t in range(idx.shape[1]):
        s += w[b, 0, idx[b, t]]
    return s


register(AHCLanes, act_lane, learn_lane, value_lane)


class AHCAgent(Learner):
    """AHC critic with Williams' Gaussian actor; real-valued actions (AHC-POS, AHC-TOR).

    Weights ``(B, 1 + 2n, size)``: CMAC 0 is the critic ``V``, CMACs ``1..n`` the
    means ``mu_j`` (initially 0) and ``n+1..2n`` the deviations ``sigma_j``
    (initially ``sigma_start``; the output used is kept within
    :attr:`AHCConfig.sigma_bounds`).  Each joint's action is drawn from
    ``N(mu_j(x), sigma_j(x))`` (``mu_j`` when greedy) with no preset range.

    :meth:`learn` computes the TD error of Eq. 1, ``eps = r + gamma * V(x_{t+1}) - V(x_t)``
    (``V = 0`` after a terminal state); Eq. 2 moves ``V`` and Eq. 4 moves ``mu`` and
    ``sigma`` of every queued state by ``lambda^k`` times the step, with the
    characteristic eligibilities of Eq. 3 as the actor's traces.
    """

    kind = "ahc"

    def __init__(
        self,
        config: AHCConfig,
        lower: np.ndarray,
        upper: np.ndarray,
        seeds: np.ndarray,
        continuous: np.ndarray | None = None,
    ) -> None:
        super().__init__(config, lower, upper, seeds, continuous)
        n, size, b = self.n, self.coder.size, self.batch
        self.weights = np.zeros((b, 1 + 2 * n, size), dtype=config.cmac.dtype)
        self.weights[:] = self.initial_weights(0)  # the same for every seed
        self.queue = TraceQueue(b, config.queue, self.coder.tilings, 3 * n, np.float64)
        alpha, beta = self.step_sizes
        self.lanes = AHCLanes(
            self.weights,
            self.idx,
            self.idx_next,
            np.zeros(b),
            np.zeros((b, n)),
            np.zeros((b, n)),
            np.zeros((b, n)),
            np.zeros((b, n)),
            self.rng,
            self.queue.idx,
            self.queue.extra,
            self.queue.length,
            np.zeros(b),
            *config.sigma_bounds,
            alpha,
            beta,
            config.gamma,
            config.lam,
        )

    @property
    def step_sizes(self) -> tuple[float, float]:
        """``(alpha, beta)`` per weight: Table 1's values divided by the number of tilings."""
        t = self.coder.tilings
        return self.config.alpha / t, self.config.beta / t

    def initial_weights(self, seed: int) -> np.ndarray:
        """The weights ``(1 + 2n, size)`` every lane starts from, whatever its ``seed``: V and
        mu at 0, sigma at ``sigma_start`` divided among the tilings."""
        w = np.zeros(self.weights.shape[1:], dtype=self.weights.dtype)
        w[1 + self.n :] = self.config.sigma_start / self.coder.tilings
        return w

    def lane_values(self, obs: np.ndarray, lane: int) -> np.ndarray:
        """Lane ``lane``'s critic ``V(x)`` in many states ``obs`` ``(K, 2n)``: ``(K,)``
        (float64 sums of the tilings' weights)."""
        idx = self.coder.indices(obs)
        return self.weights[lane, 0][idx].astype(np.float64).sum(axis=1)
