"""Tests of the learners of :mod:`armrl.learn.agents` against the paper's update rules.

Every rule is checked on hand-built cases with a tiny tile coder (two tilings,
four cells per joint angle, states placed at cell centres so that no two of
them share a cell) and controlled weights, rewards and terminal flags:

* Eq. 1-2, the AHC critic: the TD error ``eps = r + gamma V(x') - V(x)`` (``V = 0``
  after a terminal state); each active weight of the current state moves by
  ``alpha / T * eps`` and of the state ``k`` steps back by
  ``alpha / T * eps * lambda^k``; the queue holds at most 5 states and is
  emptied when a trial ends.
* Eq. 3-4, Williams' actor: ``mu`` moves toward ``a`` when ``eps > 0`` and away
  when ``eps < 0``; ``sigma`` shrinks when ``|a - mu| < sigma`` and grows when
  ``|a - mu| > sigma`` (for ``eps > 0``), by exactly the characteristic
  eligibilities; the ``sigma`` used stays within ``AHCConfig.sigma_bounds`` and
  pushes further outside a bound are suppressed.
* Eq. 5, Q-learning: ``Q(x, a)`` moves by ``beta / T * (r + gamma max_l Q(y, l) -
  Q(x, a))`` per weight, only in the chosen action's CMAC of each joint, with
  the same ``lambda^k`` queue.
* Eq. 6, Boltzmann exploration: choice frequencies match ``exp(Q / tau) / sum``
  (chi-square test); greedy choice is the argmax.
* The ``active`` mask: inactive lanes neither draw (random stream unchanged) nor
  learn, and do not change what the active lanes do.
* AHC's greedy action is ``mu`` and actions are not clipped by the agent.
* :class:`AHCConfig` and :class:`QConfig` refuse contradictory values (an empty Q action
  set, ``q_init``
  low above high, a sigma floor above its cap) with a :class:`ConfigError` naming the
  key, prefixed with the table's (``agent.``) when built from a table.
"""

from __future__ import annotations

import numpy as np
import pytest

from armrl.config import from_table
from armrl.errors import ConfigError
from armrl.learn.agents import make_agent
from armrl.learn.ahc import AHCAgent, AHCConfig
from armrl.learn.qlearning import QAgent, QConfig
from armrl.learn.tiles import CMACConfig

LOWER = np.array([-1.0, -1.0])
UPPER = np.array([1.0, 1.0])
TINY = CMACConfig(tilings=2, angle_tiles=4, velocity_tiles=1, velocity_range=1.0, dtype="float64")
T = TINY.tilings
ACTIONS = (-1.0, 0.0, 1.0, 2.0)


def ahc(lanes: int = 1, **kw) -> AHCAgent:
    kw = {"alpha": 0.1, "beta": 0.05, "sigma_start": 1.0, **kw}
    return AHCAgent(AHCConfig(cmac=TINY, **kw), LOWER, UPPER, np.arange(lanes))


def qagent(lanes: int = 1, **kw) -> QAgent:
    kw = {"beta": 0.5, "actions": ACTIONS, **kw}
    return QAgent(QConfig(cmac=TINY, **kw), LOWER, UPPER, np.arange(lanes))


def state(i1: int, i2: int, lanes: int = 1) -> np.ndarray:
    """The state at cell centre ``(i1, i2)`` of the angle grid, at rest, for every lane."""
    x = np.array([-0.75 + 0.5 * i1, 0.0, -0.75 + 0.5 * i2, 0.0])
    return np.tile(x, (lanes, 1))


PATH = [
    state(i, j)
    for i, j in ((0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (2, 1), (1, 1), (0, 1), (0, 2), (1, 2))
]


def test_path_states_have_disjoint_cells():
    agent = ahc()
    cells = np.concatenate([agent.coder.indices(x)[0] for x in PATH])
    assert len(set(cells.tolist())) == len(cells)


def outputs(agent: AHCAgent, x: np.ndarray) -> np.ndarray:
    """All CMAC outputs ``(B, 1 + 2n)`` of an AHC agent at states ``x``."""
    idx = agent.coder.indices(x)
    return agent.weights[np.arange(agent.batch)[:, None], :, idx].sum(axis=1)


def spread(agent, x: np.ndarray, per_cmac: np.ndarray) -> np.ndarray:
    """The weight change that moves every active weight of CMAC ``c`` by ``per_cmac[b, c]``."""
    out = np.zeros_like(agent.weights)
    idx = agent.coder.indices(x)
    for b in range(agent.batch):
        out[b][:, idx[b]] += per_cmac[b][:, None]
    return out


# -- Eq. 1-2: the critic ---------------------------------------------------------------------------
@pytest.mark.parametrize("terminal", [False, True])
def test_td_error_and_critic_step(terminal):
    agent = ahc()
    rng = np.random.default_rng(0)
    agent.weights[:, 0] = rng.normal(0.0, 0.2, agent.weights[:, 0].shape)
    x0, x1 = PATH[0], PATH[1]
    v0, v1 = agent.value(x0)[0], agent.value(x1)[0]
    agent.act(x0)
    before = agent.weights.copy()
    eps = agent.learn(x1, np.array([0.3]), np.array([terminal]), np.array([terminal]))
    expected = 0.3 + (0.0 if terminal else 0.95 * v1) - v0
    assert eps.shape == (1,)
    assert eps[0] == pytest.approx(expected, abs=1e-12)
    change = agent.weights[:, 0] - before[:, 0]
    want = np.zeros_like(change)
    want[0, agent.coder.indices(x0)[0]] = 0.1 / T * expected
    np.testing.assert_allclose(change, want, rtol=0, atol=1e-14)
    assert agent.value(x0)[0] - v0 == pytest.approx(0.1 * expected, abs=1e-12)


@pytest.mark.parametrize("lam", [0.5, 0.8])
def test_trace_queue_weights_lambda_k(lam):
    """Step t moves the state k < 5 steps back by alpha / T * eps_t * lambda^k (critic) and
    beta / T * eps_t * lambda^k * e(t - k) (actor); older states do not move."""
    agent = ahc(lam=lam, beta=0.005)
    rng = np.random.default_rng(1)
    agent.weights[:, 0] = rng.normal(0.0, 0.2, agent.weights[:, 0].shape)
    agent.weights[:, 1:3] = rng.normal(0.0, 0.1, agent.weights[:, 1:3].shape)
    agent.weights[:, 3:5] = 0.5 / T
    alpha, beta, n = 0.1 / T, 0.005 / T, 2
    lo, hi = agent.config.sigma_bounds
    elig = []  # [e_mu (n), e_sigma (n)] of each step, from the parameters at its action
    for t in range(len(PATH) - 1):
        out = outputs(agent, PATH[t])
        mu, sigma = out[0, 1 : 1 + n], out[0, 1 + n :]
        assert (lo < sigma).all() and (sigma < hi).all()  # no bound involved here
        a = agent.act(PATH[t])[0]
        elig.append(np.concatenate([(a - mu) / sigma**2, ((a - mu) ** 2 - sigma**2) / sigma**3]))
        before = agent.weights.copy()
        eps = agent.learn(
            PATH[t + 1], rng.uniform(-0.5, 0.5, 1), np.array([False]), np.array([False])
        )[0]
        assert agent.queue.length[0] == min(t + 1, 5)
        want = np.zeros_like(before)
        for k in range(min(t + 1, 5)):
            per = np.concatenate([[alpha * eps], beta * eps * elig[t - k]]) * lam**k
            want += spread(agent, PATH[t - k], per[None])
        np.testing.assert_allclose(agent.weights - before, want, rtol=1e-9, atol=1e-14)
    assert agent.queue.idx.shape[1] == 5


def test_queue_emptied_at_end_of_trial():
    agent = ahc()
    rng = np.random.default_rng(2)
    agent.weights[:, 0] = rng.normal(0.0, 0.2, agent.weights[:, 0].shape)
    trial_a, trial_b = PATH[:3], PATH[5:9]
    for t, x in enumerate(trial_a):
        agent.act(x)
        done = t == len(trial_a) - 1
        agent.learn(PATH[3], np.array([0.2]), np.array([done]), np.array([done]))
    assert agent.queue.length[0] == 0
    old = np.concatenate([agent.coder.indices(x)[0] for x in trial_a])
    frozen = agent.weights[:, :, old].copy()
    for t, x in enumerate(trial_b[:-1]):
        agent.act(x)
        agent.learn(trial_b[t + 1], np.array([-0.3]), np.array([False]), np.array([False]))
        assert agent.queue.length[0] == t + 1
    np.testing.assert_array_equal(agent.weights[:, :, old], frozen)
    # a time-out ends the trial too (done without terminal): the queue is emptied as well
    agent.act(trial_b[-1])
    agent.learn(PATH[0], np.array([0.0]), np.array([False]), np.array([True]))
    assert agent.queue.length[0] == 0


# -- Eq. 3-4: the actor ----------------------------------------------------------------------------
@pytest.mark.parametrize("reward", [0.2, -0.2])
def test_actor_step_direction_and_magnitude(reward):
    lanes, n, beta = 200, 2, 0.05
    agent = ahc(lanes)
    agent.weights[:, 1 : 1 + n] = 0.1  # mu = 0.2
    agent.weights[:, 1 + n :] = 0.15  # sigma = 0.3, inside [0.01, 1]
    x = state(1, 2, lanes)
    a = agent.act(x)
    mu, sigma = 0.2, 0.3
    before = outputs(agent, x)
    # terminal with V = 0: eps = r
    eps = agent.learn(
        state(0, 0, lanes), np.full(lanes, reward), np.ones(lanes, bool), np.ones(lanes, bool)
    )
    np.testing.assert_allclose(eps, reward)
    moved = outputs(agent, x) - before
    d_mu, d_sigma = moved[:, 1 : 1 + n], moved[:, 1 + n :]
    np.testing.assert_allclose(d_mu, beta * reward * (a - mu) / sigma**2, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(
        d_sigma, beta * reward * ((a - mu) ** 2 - sigma**2) / sigma**3, rtol=1e-9, atol=1e-14
    )
    # per weight: beta / T times the same
    idx = agent.coder.indices(x)[0]
    np.testing.assert_allclose(
        agent.weights[:, 1 : 1 + n, idx[0]] - 0.1,
        beta / T * reward * (a - mu) / sigma**2,
        rtol=1e-9,
        atol=1e-14,
    )
    # mu toward a when eps > 0, away when eps < 0
    assert (np.sign(d_mu) == np.sign(reward) * np.sign(a - mu)).all()
    # sigma: shrinks for |a - mu| < sigma and grows for |a - mu| > sigma (when eps > 0)
    inside = np.abs(a - mu) < sigma
    assert 0 < inside.sum() < inside.size
    assert (np.sign(d_sigma[inside]) == -np.sign(reward)).all()
    assert (np.sign(d_sigma[~inside]) == np.sign(reward)).all()
    # the critic moved by alpha * eps, at x only
    np.testing.assert_allclose(moved[:, 0], 0.1 * reward, rtol=1e-9)


def test_sigma_bounds_default_and_override():
    assert AHCConfig(sigma_start=0.2).sigma_bounds == pytest.approx((0.002, 0.2))
    assert AHCConfig(sigma_start=10.0).sigma_bounds == pytest.approx((0.1, 10.0))
    cfg = AHCConfig(sigma_start=0.2, sigma_min=0.05, sigma_max=0.5)
    assert cfg.sigma_bounds == (0.05, 0.5)


@pytest.mark.parametrize("raw, used", [(5.0, 1.0), (0.001, 0.01)])
def test_sigma_used_is_clipped_to_bounds(raw, used):
    """Raw sigma above the cap (below the floor) acts as the cap (floor)."""
    lanes, n = 400, 2
    agent = ahc(lanes)  # sigma_start 1: bounds [0.01, 1]
    agent.weights[:, 1 + n :] = raw / T
    x = state(2, 2, lanes)
    a = agent.act(x)  # mu = 0
    assert a.std() == pytest.approx(used, rel=0.1)
    before = outputs(agent, x)
    agent.learn(state(0, 0, lanes), np.full(lanes, 0.1), np.ones(lanes, bool), np.ones(lanes, bool))
    d_mu = (outputs(agent, x) - before)[:, 1 : 1 + n]
    np.testing.assert_allclose(d_mu, 0.05 * 0.1 * a / used**2, rtol=1e-9)


@pytest.mark.parametrize("raw", [5.0, 0.001])
@pytest.mark.parametrize("reward", [0.1, -0.1])
def test_sigma_pushes_outside_a_bound_suppressed(raw, reward):
    lanes, n, beta = 400, 2, 0.05
    agent = ahc(lanes)
    lo, hi = agent.config.sigma_bounds
    sigma = hi if raw > hi else lo
    outward = 1.0 if raw > hi else -1.0
    agent.weights[:, 1 + n :] = raw / T
    x = state(2, 2, lanes)
    a = agent.act(x)
    before = outputs(agent, x)
    agent.learn(
        state(0, 0, lanes), np.full(lanes, reward), np.ones(lanes, bool), np.ones(lanes, bool)
    )
    d_sigma = (outputs(agent, x) - before)[:, 1 + n :]
    step = beta * reward * (a**2 - sigma**2) / sigma**3
    pushes_out = np.sign(step) == outward
    assert 0 < pushes_out.sum() < pushes_out.size
    np.testing.assert_array_equal(d_sigma[pushes_out], 0.0)
    np.testing.assert_allclose(d_sigma[~pushes_out], step[~pushes_out], rtol=1e-9)


def test_ahc_greedy_is_mu_and_actions_unbounded():
    lanes = 50
    agent = ahc(lanes)
    agent.weights[:, 1] = 500.0  # mu_1 = 1000
    agent.weights[:, 2] = -3.5  # mu_2 = -7
    x = state(3, 0, lanes)
    np.testing.assert_array_equal(agent.act(x, greedy=True), np.tile([1000.0, -7.0], (lanes, 1)))
    a = agent.act(x)
    assert np.abs(a - [1000.0, -7.0]).max() < 6 * 1.0  # N(mu, sigma = 1), nothing clipped
    assert a[:, 0].min() > 990.0
    assert agent.value(x).shape == (lanes,)


# -- Eq. 5: Q-learning -----------------------------------------------------------------------------
def choices(agent: QAgent, a: np.ndarray) -> np.ndarray:
    """Indices ``(B, n)`` of the actions ``a`` in the agent's action set."""
    hit = a[..., None] == agent.actions
    assert hit.sum(axis=-1).min() == 1
    return hit.argmax(axis=-1)


def q_spread(agent: QAgent, x: np.ndarray, choice: np.ndarray, per: np.ndarray) -> np.ndarray:
    """The weight change moving the active weights of ``Q_j(x, choice_j)`` by ``per[b, j]``."""
    out = np.zeros_like(agent.weights)
    idx = agent.coder.indices(x)
    for b in range(agent.batch):
        for j in range(agent.n):
            out[b, j, idx[b], choice[b, j]] += per[b, j]
    return out


def test_q_init_within_range():
    agent = qagent(3)
    q = agent.q_values(np.concatenate(PATH[:3]))
    assert q.shape == (3, 2, len(ACTIONS))
    assert (q >= 0.0).all() and (q <= 0.1).all()
    assert len(np.unique(q)) == q.size  # random, different per lane


@pytest.mark.parametrize("terminal", [False, True])
def test_q_update_eq5(terminal):
    lanes = 4
    agent = qagent(lanes)
    rng = np.random.default_rng(3)
    agent.weights[...] = rng.normal(0.0, 0.3, agent.weights.shape)
    x0, x1 = state(1, 1, lanes), state(2, 3, lanes)
    qx, qy = agent.q_values(x0), agent.q_values(x1)
    a = agent.act(x0)
    c = choices(agent, a)
    before = agent.weights.copy()
    r = np.array([0.3, -0.2, 0.0, 0.7])
    delta = agent.learn(x1, r, np.full(lanes, terminal), np.full(lanes, terminal))
    q_sel = np.take_along_axis(qx, c[..., None], axis=2)[..., 0]
    target = r[:, None] + (0.0 if terminal else 0.95 * qy.max(axis=2))
    np.testing.assert_allclose(delta, target - q_sel, rtol=1e-12, atol=1e-14)
    # only the chosen action's CMAC of each joint moves, by beta / T * delta per weight
    want = q_spread(agent, x0, c, 0.5 / T * delta)
    np.testing.assert_allclose(agent.weights - before, want, rtol=0, atol=1e-14)
    # which is Eq. 5: Q <- (1 - beta) Q + beta (r + gamma max_l Q(y, l))
    q_new = np.take_along_axis(agent.q_values(x0), c[..., None], axis=2)[..., 0]
    np.testing.assert_allclose(q_new, 0.5 * q_sel + 0.5 * target, rtol=1e-12, atol=1e-14)


def test_q_trace_queue_weights_lambda_k():
    agent = qagent(lam=0.6)
    rng = np.random.default_rng(4)
    agent.weights[...] = rng.normal(0.0, 0.3, agent.weights.shape)
    picks = []
    for t in range(len(PATH) - 1):
        picks.append(choices(agent, agent.act(PATH[t])))
        before = agent.weights.copy()
        delta = agent.learn(
            PATH[t + 1], rng.uniform(-0.5, 0.5, 1), np.array([False]), np.array([False])
        )
        assert agent.queue.length[0] == min(t + 1, 5)
        want = np.zeros_like(before)
        for k in range(min(t + 1, 5)):
            want += q_spread(agent, PATH[t - k], picks[t - k], 0.5 / T * 0.6**k * delta)
        np.testing.assert_allclose(agent.weights - before, want, rtol=1e-9, atol=1e-14)


def test_q_queue_emptied_at_end_of_trial():
    agent = qagent()
    agent.weights[...] = np.random.default_rng(5).normal(0.0, 0.3, agent.weights.shape)
    for t in range(3):
        agent.act(PATH[t])
        agent.learn(PATH[t + 1], np.array([0.4]), np.array([t == 2]), np.array([t == 2]))
    assert agent.queue.length[0] == 0
    old = np.concatenate([agent.coder.indices(x)[0] for x in PATH[:3]])
    frozen = agent.weights[:, :, old].copy()
    for t in range(5, 8):
        agent.act(PATH[t])
        agent.learn(PATH[t + 1], np.array([-0.3]), np.array([False]), np.array([False]))
    np.testing.assert_array_equal(agent.weights[:, :, old], frozen)


# -- Eq. 6: Boltzmann exploration ------------------------------------------------------------------
@pytest.mark.parametrize("tau", [0.1, 1.0])
def test_boltzmann_frequencies(tau):
    lanes, calls = 1000, 20
    agent = qagent(lanes, temperature=tau)
    q = np.array([[0.0, 0.1, 0.2, -0.1], [0.05, 0.05, 0.3, -0.2]])
    agent.weights[...] = (q / T)[None, :, None, :]
    x = state(1, 2, lanes)
    counts = np.zeros((2, len(ACTIONS)))
    for _ in range(calls):
        c = choices(agent, agent.act(x))
        for j in range(2):
            counts[j] += np.bincount(c[:, j], minlength=len(ACTIONS))
    p = np.exp(q / tau) / np.exp(q / tau).sum(axis=1, keepdims=True)
    expected = p * lanes * calls
    chi2 = ((counts - expected) ** 2 / expected).sum(axis=1)
    assert (chi2 < 16.27).all(), chi2  # p = 0.001 for 3 degrees of freedom, each joint


def test_q_greedy_is_argmax():
    lanes = 20
    agent = qagent(lanes)
    agent.weights[...] = np.random.default_rng(6).normal(0.0, 0.3, agent.weights.shape)
    for x in PATH:
        xs = np.tile(x, (lanes, 1))
        best = agent.actions[agent.q_values(xs).argmax(axis=2)]
        np.testing.assert_array_equal(agent.act(xs, greedy=True), best)
    assert agent.value(xs) == pytest.approx(agent.q_values(xs).max(axis=2).mean(axis=1))


# -- the active mask -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["ahc", "q"])
def test_inactive_lanes_neither_act_nor_learn(kind):
    lanes = 3
    make = ahc if kind == "ahc" else qagent
    agent, reference = make(lanes), make(lanes)
    active = np.array([True, False, True])
    rng = np.random.default_rng(7)
    for t in range(6):
        x = np.tile(PATH[t], (lanes, 1))
        rng_before = agent.rng.copy()
        w_before = agent.weights[1].copy()
        queue_before = {k: v[1].copy() for k, v in agent.queue.arrays().items()}
        a = agent.act(x, active=active)
        a_ref = reference.act(x)
        assert agent.rng[1] == rng_before[1]
        assert (agent.rng[active] != rng_before[active]).all()
        np.testing.assert_array_equal(a[active], a_ref[active])
        r = rng.uniform(-0.5, 0.5, lanes)
        done = np.full(lanes, t == 3)
        agent.learn(np.tile(PATH[t + 1], (lanes, 1)), r, done, done, active=active)
        reference.learn(np.tile(PATH[t + 1], (lanes, 1)), r, done, done)
        np.testing.assert_array_equal(agent.weights[1], w_before)
        for k, v in agent.queue.arrays().items():
            np.testing.assert_array_equal(v[1], queue_before[k])
        # the active lanes do exactly what they do with every lane active
        np.testing.assert_array_equal(agent.weights[active], reference.weights[active])


def test_make_agent_and_state_roundtrip():
    a = make_agent(QConfig(actions=ACTIONS, cmac=TINY), LOWER, UPPER, np.arange(2))
    assert isinstance(a, QAgent)
    b = make_agent(QConfig(actions=ACTIONS, cmac=TINY), LOWER, UPPER, np.arange(2) + 9)
    assert not np.array_equal(a.weights, b.weights)
    b.load_state(a.state())
    for k, v in a.state().items():
        np.testing.assert_array_equal(b.state()[k], v)
    with pytest.raises(ValueError, match="shape"):
        ahc(2).load_state(a.state())
    with pytest.raises(ConfigError, match="^actions: a Q agent"):
        QAgent(QConfig(cmac=TINY), LOWER, UPPER, np.arange(1))


@pytest.mark.parametrize(
    "values, message",
    [
        ({"kind": "q"}, r"^actions: a Q agent \(kind = 'q'\) needs a non-empty action set"),
        (
            {"kind": "q", "actions": (0.0,), "q_init": (0.2, 0.1)},
            r"^q_init: low must not exceed high, got \[0.2, 0.1\]",
        ),
        ({"sigma_start": 1.0, "sigma_min": 0.5, "sigma_max": 0.2}, r"^sigma_min: .* 0.5 .* 0.2"),
        (
            {"sigma_start": 1.0, "sigma_min": 2.0},
            r"^sigma_min: the sigma floor 2 exceeds the cap 1",
        ),
        ({"sigma_start": 1.0, "sigma_max": 0.001}, r"^sigma_max: the sigma floor 0.01 exceeds"),
    ],
)
def test_agent_config_refuses_contradictory_values(values, message):
    cls = QConfig if values.get("kind") == "q" else AHCConfig
    with pytest.raises(ConfigError, match=message):
        cls(**values)
    # from a table, the key is named in full
    with pytest.raises(ConfigError, match=r"^agent\." + message.removeprefix("^")):
        from_table(cls, values, "agent")


def test_agent_config_accepts_equal_bounds():
    assert AHCConfig(sigma_start=1.0, sigma_min=0.3, sigma_max=0.3).sigma_bounds == (0.3, 0.3)
    assert QConfig(actions=(0.0,), q_init=(0.1, 0.1)).q_init == (0.1, 0.1)


@pytest.mark.parametrize("make", [ahc, qagent])
def test_lane_values_are_that_lanes_value_in_every_state(make):
    agent = make(lanes=3)
    rng = np.random.default_rng(4)
    agent.weights[...] = rng.normal(size=agent.weights.shape)
    obs = rng.uniform(-1.2, 1.2, (9, 4))
    for lane in range(3):
        expected = [agent.value(np.tile(x, (3, 1)))[lane] for x in obs]
        np.testing.assert_allclose(agent.lane_values(obs, lane), expected, rtol=1e-12)
