"""The paper's two learners on CMACs, batched over independent lanes.

:class:`AHCAgent`
    Adaptive Heuristic Critic with Williams' Gaussian hill-climbing actor
    (section 2.1): ``1 + 2n`` CMACs per lane (``V, mu_1, sigma_1, ..., mu_n, sigma_n``).
:class:`QAgent`
    Q-learning with Boltzmann exploration (section 2.2): one CMAC per action per
    joint, ``11 n`` per lane; each joint picks its own action.

Both keep, as the paper does (section 3), a queue of the last ``K = 5`` states
(and actions) of the current trial: when a TD error arrives, the entry ``k``
steps back is updated with weight ``lambda^k``, which is TD(lambda) with an
accumulating eligibility trace cut after ``K`` steps.  The queue is emptied
when a trial ends.

Step sizes are per output: a CMAC with ``T`` tilings moves each active weight
by ``alpha / T * ...`` so that its output moves by ``alpha * ...``.

Every lane is the paper's sequential on-line algorithm with its own random
stream; the kernels loop over lanes inside numba, so one call moves the batch
and a lane's numbers do not depend on the lanes beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from armrl.config import field
from armrl.errors import ConfigError
from armrl.learn.tiles import CMACConfig, TileCoder, cmac_values, normal, seed_streams, uniform

Q_POS_ACTIONS = (-0.4, -0.2, -0.1, -0.05, -0.025, 0.0, 0.025, 0.05, 0.1, 0.2, 0.4)
Q_TOR_ACTIONS = (-10.0, -5.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 5.0, 10.0)


@dataclass(frozen=True)
class AgentConfig:
    """Learning parameters (Table 1) of either learner; unused ones are ignored."""

    kind: str = field("ahc", choices=("ahc", "q"), doc="ahc (AHC-Williams) or q (Q-learning)")
    gamma: float = field(0.95, ge=0.0, le=1.0, doc="discount factor, Eq. 1 and 5")
    lam: float = field(0.5, ge=0.0, le=1.0, doc="trace decay lambda")
    queue: int = field(5, ge=1, le=100, doc="states kept in the eligibility queue")
    alpha: float = field(0.1, ge=0.0, doc="critic step size, Eq. 2 (AHC)")
    beta: float = field(0.005, ge=0.0, doc="actor step size Eq. 4 (AHC) or Q step size Eq. 5")
    sigma_start: float = field(0.1, gt=0.0, doc="initial sigma (AHC)")
    sigma_min: float | None = field(None, gt=0.0, doc="sigma floor (default sigma_start/100)")
    sigma_max: float | None = field(None, gt=0.0, doc="sigma cap (default sigma_start)")
    actions: tuple[float, ...] = field((), doc="discrete actions per joint (Q)")
    temperature: float = field(0.01, gt=0.0, doc="Boltzmann temperature, Eq. 6 (Q)")
    q_init: tuple[float, float] = field((0.0, 0.1), doc="range of random initial Q values")
    cmac: CMACConfig = field(CMACConfig())

    def __post_init__(self) -> None:
        """Checks between fields, as :class:`~armrl.errors.ConfigError` naming the key."""
        if self.kind == "q" and not self.actions:
            raise ConfigError("actions: a Q agent (kind = 'q') needs a non-empty action set")
        if self.q_init[0] > self.q_init[1]:
            raise ConfigError(f"q_init: low must not exceed high, got {list(self.q_init)}")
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


class _Queue:
    """The eligibility queue of every lane: the last ``K`` states' cells and extras."""

    def __init__(self, batch: int, length: int, tilings: int, extra: int, dtype) -> None:
        self.idx = np.zeros((batch, length, tilings), dtype=np.int64)
        self.extra = np.zeros((batch, length, extra), dtype=dtype)
        self.length = np.zeros(batch, dtype=np.int64)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"queue_idx": self.idx, "queue_extra": self.extra, "queue_len": self.length}

    @property
    def nbytes(self) -> int:
        return self.idx[0].nbytes + self.extra[0].nbytes + self.length[0:1].nbytes


class _Agent:
    """What both learners share: the tile coder, lanes, random streams and saving."""

    kind = ""

    def __init__(
        self, config: AgentConfig, lower: np.ndarray, upper: np.ndarray, seeds: np.ndarray
    ) -> None:
        self.config = config
        self.lower, self.upper = np.asarray(lower), np.asarray(upper)
        self.seeds = np.asarray(seeds)
        self.n = len(lower)
        self.batch = len(seeds)
        self.coder = TileCoder.for_arm(lower, upper, config.cmac)
        self.rng = seed_streams(np.asarray(seeds))
        self._idx = np.zeros((self.batch, self.coder.tilings), dtype=np.int64)
        self._idx_next = np.zeros_like(self._idx)
        self.weights = np.zeros(0)
        self.queue: _Queue

    def _active(self, active: np.ndarray | None) -> np.ndarray:
        if active is None:
            return np.ones(self.batch, dtype=bool)
        return np.asarray(active, dtype=bool)

    @property
    def step_sizes(self) -> tuple[float, float]:
        """``(alpha, beta)`` per weight: Table 1's values divided by the number of tilings."""
        t = self.coder.tilings
        return self.config.alpha / t, self.config.beta / t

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


class AHCAgent(_Agent):
    """AHC critic with Williams' Gaussian actor; real-valued actions (AHC-POS, AHC-TOR).

    Weights ``(B, 1 + 2n, size)``: CMAC 0 is the critic ``V``, CMACs ``1..n`` the
    means ``mu_j`` (initially 0) and ``n+1..2n`` the deviations ``sigma_j``
    (initially ``sigma_start``; the output used is kept within
    :attr:`AgentConfig.sigma_bounds`).  Each joint's action is drawn from
    ``N(mu_j(x), sigma_j(x))`` with no preset range.
    """

    kind = "ahc"

    def __init__(
        self, config: AgentConfig, lower: np.ndarray, upper: np.ndarray, seeds: np.ndarray
    ) -> None:
        super().__init__(config, lower, upper, seeds)
        n, size = self.n, self.coder.size
        self.weights = np.zeros((self.batch, 1 + 2 * n, size), dtype=config.cmac.dtype)
        self.weights[:, 1 + n :] = config.sigma_start / self.coder.tilings
        # extras per queued step: e_mu (n), e_sigma (n), sigma side (n: -1 floor, +1 cap)
        self.queue = _Queue(self.batch, config.queue, self.coder.tilings, 3 * n, np.float64)
        self._v = np.zeros(self.batch)
        self._a = np.zeros((self.batch, n))
        self._mu = np.zeros((self.batch, n))
        self._sigma = np.zeros((self.batch, n))
        self._side = np.zeros((self.batch, n))

    def act(
        self, obs: np.ndarray, greedy: bool = False, active: np.ndarray | None = None
    ) -> np.ndarray:
        """Draw actions ``(B, n)`` from ``N(mu(x), sigma(x))`` (or ``mu`` when ``greedy``).

        Lanes where ``active`` is false draw nothing and keep their random stream.
        """
        self.coder.indices(obs, self._idx)
        lo, hi = self.config.sigma_bounds
        ahc_act(
            self.weights,
            self._idx,
            lo,
            hi,
            greedy,
            self._active(active),
            self.rng,
            self._v,
            self._a,
            self._mu,
            self._sigma,
            self._side,
        )
        return self._a.copy()

    def learn(
        self,
        obs_next: np.ndarray,
        reward: np.ndarray,
        terminal: np.ndarray,
        done: np.ndarray,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Update critic and actor from the transition that followed :meth:`act`.

        Eq. 1 gives the TD error ``eps = r + gamma * V(x_{t+1}) - V(x_t)`` (``V = 0``
        after a terminal state).  Eq. 2 moves ``V`` and Eq. 4 moves ``mu`` and
        ``sigma`` of every queued state by ``lambda^k`` times the step, with the
        characteristic eligibilities of Eq. 3 as the actor's traces.

        Returns
        -------
        numpy.ndarray
            The TD errors ``(B,)``.
        """
        self.coder.indices(obs_next, self._idx_next)
        alpha, beta = self.step_sizes
        eps = np.empty(self.batch)
        ahc_learn(
            self.weights,
            self._idx,
            self._idx_next,
            self._v,
            self._a,
            self._mu,
            self._sigma,
            self._side,
            np.asarray(reward, float),
            np.asarray(terminal, bool),
            np.asarray(done, bool),
            self._active(active),
            self.queue.idx,
            self.queue.extra,
            self.queue.length,
            alpha,
            beta,
            self.config.gamma,
            self.config.lam,
            eps,
        )
        return eps

    def kernel_args(self) -> tuple:
        """The learners' arrays and constants as :func:`armrl.train.fused.ahc_steps` takes them:
        ``(weights, idx, idx_next, v, a, mu, sigma, side, rng, queue idx, queue extra,
        queue length, sigma floor, sigma cap, alpha, beta, gamma, lambda)``, the arrays
        shared, not copied."""
        q, cfg = self.queue, self.config
        return (
            self.weights,
            self._idx,
            self._idx_next,
            self._v,
            self._a,
            self._mu,
            self._sigma,
            self._side,
            self.rng,
            q.idx,
            q.extra,
            q.length,
            *cfg.sigma_bounds,
            *self.step_sizes,
            cfg.gamma,
            cfg.lam,
        )

    def value(self, obs: np.ndarray) -> np.ndarray:
        """The critic ``V(x)`` for states ``(B, d)`` of each lane's own CMAC."""
        idx = self.coder.indices(obs)
        out = np.empty((self.batch, 1))
        cmac_values(self.weights[:, :1], idx, out)
        return out[:, 0]


@nb.njit(cache=True, inline="always")
def ahc_act_lane(w, idx, lo, hi, greedy, rng, v, a, mu, sigma, side, b):  # pragma: no cover
    """Critic value, Gaussian parameters and sampled action of lane ``b``."""
    n = a.shape[1]
    s = 0.0
    for t in range(idx.shape[1]):
        s += w[b, 0, idx[b, t]]
    v[b] = s
    for j in range(n):
        m = 0.0
        sg = 0.0
        for t in range(idx.shape[1]):
            m += w[b, 1 + j, idx[b, t]]
            sg += w[b, 1 + n + j, idx[b, t]]
        side[b, j] = -1.0 if sg < lo else (1.0 if sg > hi else 0.0)
        sg = min(max(sg, lo), hi)
        mu[b, j] = m
        sigma[b, j] = sg
        a[b, j] = m if greedy else m + sg * normal(rng, b)


@nb.njit(cache=True)
def ahc_act(w, idx, lo, hi, greedy, active, rng, v, a, mu, sigma, side):  # pragma: no cover
    """Critic value, Gaussian parameters and sampled action of every active lane."""
    for b in range(w.shape[0]):
        if active[b]:
            ahc_act_lane(w, idx, lo, hi, greedy, rng, v, a, mu, sigma, side, b)


@nb.njit(cache=True, inline="always")
def ahc_learn_lane(
    w,
    idx,
    idx_next,
    v,
    a,
    mu,
    sigma,
    side,
    reward,
    terminal,
    done,
    q_idx,
    q_extra,
    q_len,
    alpha,
    beta,
    gamma,
    lam,
    b,
):  # pragma: no cover
    """Eq. 1-4 for lane ``b`` with its trace queue (see :meth:`AHCAgent.learn`); ``reward``,
    ``terminal`` and ``done`` are the lane's.  Returns the TD error."""
    n = a.shape[1]
    big_k, tilings = q_idx.shape[1], q_idx.shape[2]
    v_next = 0.0
    if not terminal:
        for t in range(tilings):
            v_next += w[b, 0, idx_next[b, t]]
    eps = reward + gamma * v_next - v[b]  # Eq. 1
    for k in range(big_k - 1, 0, -1):  # element by element: no temporary copies
        for t in range(tilings):
            q_idx[b, k, t] = q_idx[b, k - 1, t]
        for e in range(q_extra.shape[2]):
            q_extra[b, k, e] = q_extra[b, k - 1, e]
    for t in range(tilings):
        q_idx[b, 0, t] = idx[b, t]
    for j in range(n):  # Eq. 3: characteristic eligibilities
        d = a[b, j] - mu[b, j]
        s2 = sigma[b, j] * sigma[b, j]
        q_extra[b, 0, j] = d / s2
        q_extra[b, 0, n + j] = (d * d - s2) / (s2 * sigma[b, j])
        q_extra[b, 0, 2 * n + j] = side[b, j]
    q_len[b] = min(q_len[b] + 1, big_k)
    decay = 1.0
    for k in range(q_len[b]):
        dv = alpha * eps * decay  # Eq. 2
        for t in range(tilings):
            w[b, 0, q_idx[b, k, t]] += dv
        for j in range(n):  # Eq. 4
            dmu = beta * eps * decay * q_extra[b, k, j]
            dsg = beta * eps * decay * q_extra[b, k, n + j]
            sd = q_extra[b, k, 2 * n + j]
            if (sd < 0.0 and dsg < 0.0) or (sd > 0.0 and dsg > 0.0):
                dsg = 0.0  # sigma held at its bound: do not push it further out
            for t in range(tilings):
                w[b, 1 + j, q_idx[b, k, t]] += dmu
                w[b, 1 + n + j, q_idx[b, k, t]] += dsg
        decay *= lam
    if done:
        q_len[b] = 0
    return eps


@nb.njit(cache=True)
def ahc_learn(
    w,
    idx,
    idx_next,
    v,
    a,
    mu,
    sigma,
    side,
    reward,
    terminal,
    done,
    active,  # pragma: no cover
    q_idx,
    q_extra,
    q_len,
    alpha,
    beta,
    gamma,
    lam,
    eps_out,
):
    """Eq. 1-4 for every active lane, with the trace queue (see :meth:`AHCAgent.learn`)."""
    for b in range(w.shape[0]):
        if active[b]:
            eps_out[b] = ahc_learn_lane(
                w,
                idx,
                idx_next,
                v,
                a,
                mu,
                sigma,
                side,
                reward[b],
                terminal[b],
                done[b],
                q_idx,
                q_extra,
                q_len,
                alpha,
                beta,
                gamma,
                lam,
                b,
            )


@nb.njit(cache=True, inline="always")
def ahc_value_lane(w, idx, b):  # pragma: no cover
    """The critic ``V(x)`` of lane ``b`` at the cells ``idx[b]`` (float64 sum, as
    :func:`armrl.learn.tiles.cmac_values`)."""
    s = 0.0
    for t in range(idx.shape[1]):
        s += w[b, 0, idx[b, t]]
    return s


class QAgent(_Agent):
    """Q-learning with Boltzmann exploration; discrete actions (Q-POS, Q-TOR).

    Weights ``(B, n, size, A)``: for joint ``j`` and action ``l`` the CMAC
    ``Q_j(x, l)``, initialised at random in ``q_init`` (Table 1, note b).  Each
    joint draws its action from the Boltzmann distribution of Eq. 6 over its own
    ``A`` values, with temperature ``tau``: ``P(l | x) = exp(Q_j(x, l) / tau) /
    sum_m exp(Q_j(x, m) / tau)``; the paper writes ``tau = 1``.

    Traces are not cut after exploratory actions (the paper updates "the
    preceding state-action pairs" without exception): this is the naive Q(lambda).
    """

    kind = "q"

    def __init__(
        self, config: AgentConfig, lower: np.ndarray, upper: np.ndarray, seeds: np.ndarray
    ) -> None:
        super().__init__(config, lower, upper, seeds)
        self.actions = np.asarray(config.actions, dtype=float)
        n, size, count = self.n, self.coder.size, len(self.actions)
        self.weights = np.empty((self.batch, n, size, count), dtype=config.cmac.dtype)
        lo, hi = config.q_init
        for lane, seed in enumerate(np.asarray(seeds)):
            init = np.random.default_rng([int(seed), 1]).uniform(lo, hi, self.weights.shape[1:])
            self.weights[lane] = init / self.coder.tilings
        self.queue = _Queue(self.batch, config.queue, self.coder.tilings, n, np.int64)
        self._choice = np.zeros((self.batch, n), dtype=np.int64)
        self._qsel = np.zeros((self.batch, n))

    def act(
        self, obs: np.ndarray, greedy: bool = False, active: np.ndarray | None = None
    ) -> np.ndarray:
        """Each joint's action ``(B, n)`` by Eq. 6 (or the best one when ``greedy``).

        Lanes where ``active`` is false draw nothing and keep their random stream.
        """
        self.coder.indices(obs, self._idx)
        q_act(
            self.weights,
            self._idx,
            self.config.temperature,
            greedy,
            self._active(active),
            self.rng,
            self._choice,
            self._qsel,
        )
        return self.actions[self._choice]

    def learn(
        self,
        obs_next: np.ndarray,
        reward: np.ndarray,
        terminal: np.ndarray,
        done: np.ndarray,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Eq. 5 for every joint's chosen action and the queued pairs before it.

        ``delta_j = r + gamma * max_l Q_j(y, l) - Q_j(x, a_j)`` (no bootstrap after a
        terminal state); the pair ``k`` steps back moves by ``beta * lambda^k * delta_j``.

        Returns
        -------
        numpy.ndarray
            The TD errors ``(B, n)``.
        """
        self.coder.indices(obs_next, self._idx_next)
        _, beta = self.step_sizes
        delta = np.empty((self.batch, self.n))
        q_learn(
            self.weights,
            self._idx,
            self._idx_next,
            self._choice,
            self._qsel,
            np.asarray(reward, float),
            np.asarray(terminal, bool),
            np.asarray(done, bool),
            self._active(active),
            self.queue.idx,
            self.queue.extra,
            self.queue.length,
            beta,
            self.config.gamma,
            self.config.lam,
            delta,
        )
        return delta

    def kernel_args(self) -> tuple:
        """The learners' arrays and constants as :func:`armrl.train.fused.q_steps` takes them:
        ``(weights, idx, idx_next, choice, qsel, rng, actions, queue idx, queue actions,
        queue length, temperature, beta, gamma, lambda, n in the weights' precision)``, the
        arrays shared, not copied."""
        q, cfg = self.queue, self.config
        return (
            self.weights,
            self._idx,
            self._idx_next,
            self._choice,
            self._qsel,
            self.rng,
            self.actions,
            q.idx,
            q.extra,
            q.length,
            cfg.temperature,
            self.step_sizes[1],
            cfg.gamma,
            cfg.lam,
            self.weights.dtype.type(self.n),
        )

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``Q_j(x, l)`` for states ``(B, d)``: ``(B, n, A)``."""
        idx = self.coder.indices(obs)
        return self.weights[np.arange(self.batch)[:, None], :, idx].sum(axis=1)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """``max_l Q_j(x, l)`` averaged over joints, ``(B,)``: the Q agent's state value.

        In the weights' precision: ``q_values(obs).max(axis=2).mean(axis=1)`` computed
        without numpy's temporaries (:func:`q_value_lane`, equal bit for bit).
        """
        idx = self.coder.indices(obs)
        out = np.empty(self.batch, dtype=self.weights.dtype)
        q_values_mean_max(self.weights, idx, self.weights.dtype.type(self.n), out)
        return out


@nb.njit(cache=True, inline="always")
def _q_row(w, b, j, idx_b, out):  # pragma: no cover
    """``out[l] = Q_j(x, l)`` of lane ``b`` at the cells ``idx_b`` (float64 sums)."""
    for act in range(out.shape[0]):
        out[act] = 0.0
    for t in range(idx_b.shape[0]):
        for act in range(out.shape[0]):
            out[act] += w[b, j, idx_b[t], act]


@nb.njit(cache=True, inline="always")
def _row_max(q):  # pragma: no cover
    """``q.max()`` of a 1-D float array (the first NaN if any), written out: no NRT needed."""
    best = q[0]
    if best != best:
        return best
    for k in range(1, q.shape[0]):
        v = q[k]
        if v != v:
            return v
        if v > best:
            best = v
    return best


@nb.njit(cache=True, inline="always")
def q_act_lane(w, idx, temperature, greedy, rng, choice, qsel, q, p, b):  # pragma: no cover
    """Boltzmann (Eq. 6) or greedy choice of every joint of lane ``b``; ``q`` and ``p``
    ``(A,)`` are scratch."""
    count = w.shape[3]
    for j in range(w.shape[1]):
        _q_row(w, b, j, idx[b], q)
        best = 0
        for act in range(1, count):
            if q[act] > q[best]:
                best = act
        pick = best
        if not greedy:
            total = 0.0
            for act in range(count):
                p[act] = np.exp((q[act] - q[best]) / temperature)
                total += p[act]
            u = uniform(rng, b) * total
            pick = count - 1
            acc = 0.0
            for act in range(count):
                acc += p[act]
                if u < acc:
                    pick = act
                    break
        choice[b, j] = pick
        qsel[b, j] = q[pick]


@nb.njit(cache=True)
def q_act(w, idx, temperature, greedy, active, rng, choice, qsel):  # pragma: no cover
    """Boltzmann (Eq. 6) or greedy choice of every joint of every active lane."""
    count = w.shape[3]
    q = np.empty(count)
    p = np.empty(count)
    for b in range(w.shape[0]):
        if active[b]:
            q_act_lane(w, idx, temperature, greedy, rng, choice, qsel, q, p, b)


@nb.njit(cache=True, inline="always")
def q_learn_lane(
    w,
    idx,
    idx_next,
    choice,
    qsel,
    reward,
    terminal,
    done,
    q_idx,
    q_act_,
    q_len,
    beta,
    gamma,
    lam,
    delta,
    q,
    b,
):  # pragma: no cover
    """Eq. 5 with the trace queue for lane ``b`` (see :meth:`QAgent.learn`); ``reward``,
    ``terminal`` and ``done`` are the lane's, ``q`` ``(A,)`` is scratch."""
    n = w.shape[1]
    big_k, tilings = q_idx.shape[1], q_idx.shape[2]
    for j in range(n):
        best = 0.0
        if not terminal:
            _q_row(w, b, j, idx_next[b], q)
            best = _row_max(q)
        delta[b, j] = reward + gamma * best - qsel[b, j]
    for k in range(big_k - 1, 0, -1):  # element by element: no temporary copies
        for t in range(tilings):
            q_idx[b, k, t] = q_idx[b, k - 1, t]
        for j in range(n):
            q_act_[b, k, j] = q_act_[b, k - 1, j]
    for t in range(tilings):
        q_idx[b, 0, t] = idx[b, t]
    for j in range(n):
        q_act_[b, 0, j] = choice[b, j]
    q_len[b] = min(q_len[b] + 1, big_k)
    decay = 1.0
    for k in range(q_len[b]):
        for j in range(n):
            d = beta * decay * delta[b, j]
            a = q_act_[b, k, j]
            for t in range(tilings):
                w[b, j, q_idx[b, k, t], a] += d
        decay *= lam
    if done:
        q_len[b] = 0


@nb.njit(cache=True)
def q_learn(
    w,
    idx,
    idx_next,
    choice,
    qsel,
    reward,
    terminal,
    done,
    active,  # pragma: no cover
    q_idx,
    q_act_,
    q_len,
    beta,
    gamma,
    lam,
    delta,
):
    """Eq. 5 with the trace queue for every active lane (see :meth:`QAgent.learn`)."""
    q = np.empty(w.shape[3])
    for b in range(w.shape[0]):
        if active[b]:
            q_learn_lane(
                w,
                idx,
                idx_next,
                choice,
                qsel,
                reward[b],
                terminal[b],
                done[b],
                q_idx,
                q_act_,
                q_len,
                beta,
                gamma,
                lam,
                delta,
                q,
                b,
            )


@nb.njit(cache=True, inline="always")
def q_value_lane(w, idx, nf, b):  # pragma: no cover
    """``max_l Q_j(x, l)`` averaged over joints for lane ``b`` at the cells ``idx[b]``.

    Computed in the weights' precision (``nf`` is the number of joints in it), in numpy's
    order: each ``Q_j(x, l)`` summed over the tilings in turn, the joints' maxima summed
    in turn and divided by ``n``, so that it equals
    ``QAgent.q_values(obs).max(axis=2).mean(axis=1)`` bit for bit (NaN too).
    """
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
    return total / nf


@nb.njit(cache=True)
def q_values_mean_max(w, idx, nf, out):  # pragma: no cover
    """:func:`q_value_lane` of every lane: ``out`` ``(B,)``."""
    for b in range(w.shape[0]):
        out[b] = q_value_lane(w, idx, nf, b)


def make_agent(
    config: AgentConfig, lower: np.ndarray, upper: np.ndarray, seeds: np.ndarray
) -> AHCAgent | QAgent:
    """The learner of ``config.kind`` for an arm with joint limits ``lower``/``upper``."""
    cls = AHCAgent if config.kind == "ahc" else QAgent
    return cls(config, lower, upper, seeds)


def select_lanes(agent: AHCAgent | QAgent, lanes: np.ndarray) -> AHCAgent | QAgent:
    """A new agent holding copies of ``agent``'s lanes ``lanes`` (indices may repeat), e.g.
    lane 0's policy replicated once per start state."""
    lanes = np.asarray(lanes, dtype=np.int64)
    new = make_agent(agent.config, agent.lower, agent.upper, agent.seeds[lanes])
    new.load_state({k: v[lanes] for k, v in agent.state().items()})
    return new
