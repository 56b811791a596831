"""Tests of the CMAC tile coder and the per-lane random streams.

The tile coder (:class:`armrl.learn.tiles.TileCoder`) must give every state exactly
one cell per tiling, inside that tiling's block of the weight vector,
deterministically; states outside the box fall into the edge cells;
neighbouring states share most cells and distant ones none.  A CMAC on the
coder trained by least mean squares fits a smooth function of the arm's 4-D state.
The agents' memory accounting is the bytes of
their arrays, compared with the paper's Table 1.  The SplitMix64 streams of
:mod:`armrl.learn.streams` are deterministic, give uniform and normal deviates with the
right moments, and the streams of different lanes are independent: drawing in
one lane leaves the others untouched and no lane's stream is a shifted copy of
another's.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from armrl.learn.ahc import AHCAgent, AHCConfig
from armrl.learn.qlearning import Q_POS_ACTIONS, QAgent, QConfig
from armrl.learn.streams import normal, seed_streams, uniform
from armrl.learn.tiles import CMACConfig, TileCoder

# the packaged two-link arm's joint limits (armrl/data/urdf/two_link.urdf)
LOWER = np.array([-2.8, -2.6])
UPPER = np.array([2.8, 2.6])


@pytest.fixture(scope="module")
def coder() -> TileCoder:
    return TileCoder.for_arm(LOWER, UPPER, CMACConfig())


def random_states(coder: TileCoder, rng: np.random.Generator, count: int) -> np.ndarray:
    return rng.uniform(coder.lower, coder.upper, size=(count, coder.dim))


def cells(coder: TileCoder, idx: np.ndarray) -> np.ndarray:
    """Cell coordinates ``(B, T, d)`` of indices ``(B, T)``."""
    local = idx - coder.base
    return (local[..., None] // np.maximum(coder.strides, 1)) % (coder.tiles + 1)


# -- tile coder ------------------------------------------------------------------------------------
def test_for_arm_box_and_size(coder):
    cfg = CMACConfig()
    v = cfg.velocity_range
    np.testing.assert_array_equal(coder.lower, [-2.8, -v, -2.6, -v])
    np.testing.assert_array_equal(coder.upper, [2.8, v, 2.6, v])
    np.testing.assert_array_equal(coder.tiles, [cfg.angle_tiles, cfg.velocity_tiles] * 2)
    assert coder.tilings == cfg.tilings
    np.testing.assert_array_equal(coder.blocks, np.prod(coder.tiles + 1))
    assert coder.size == coder.tilings * np.prod(coder.tiles + 1)


def test_indices_one_per_tiling_in_its_block(coder):
    rng = np.random.default_rng(0)
    x = random_states(coder, rng, 5000)
    x[:100] *= 3.0  # some far outside the box
    idx = coder.indices(x)
    assert idx.shape == (len(x), coder.tilings) and idx.dtype == np.int64
    assert (idx >= 0).all() and (idx < coder.size).all()
    block = np.broadcast_to(np.arange(coder.tilings), idx.shape)
    np.testing.assert_array_equal(idx // coder.blocks[0], block)


def test_indices_deterministic(coder):
    x = random_states(coder, np.random.default_rng(1), 500)
    first = coder.indices(x)
    np.testing.assert_array_equal(coder.indices(x), first)
    fresh = TileCoder.for_arm(LOWER, UPPER, CMACConfig())
    np.testing.assert_array_equal(fresh.indices(x), first)
    out = np.full_like(first, -1)
    assert coder.indices(x, out) is out
    np.testing.assert_array_equal(out, first)
    # a state's indices do not depend on the other states of the batch
    np.testing.assert_array_equal(coder.indices(x[7:8]), first[7:8])


def test_indices_reject_wrong_shape(coder):
    with pytest.raises(ValueError, match="shape"):
        coder.indices(np.zeros((3, 5)))


def test_outside_the_box_clips_to_edge_cells(coder):
    rng = np.random.default_rng(2)
    x = random_states(coder, rng, 200)
    width = (coder.upper - coder.lower) / coder.tiles
    for k in range(coder.dim):
        for side, far in ((+1, coder.upper[k]), (-1, coder.lower[k])):
            near, distant = x.copy(), x.copy()
            near[:, k] = far + side * 1.01 * width[k]  # beyond every tiling's last cell edge
            distant[:, k] = far + side * 1e6
            c_near = cells(coder, coder.indices(near))
            np.testing.assert_array_equal(coder.indices(distant), coder.indices(near))
            edge = coder.tiles[k] if side > 0 else 0
            assert (c_near[:, :, k] == edge).all()


def test_neighbours_share_most_tiles_distant_none(coder):
    rng = np.random.default_rng(3)
    x = random_states(coder, rng, 1000)
    width = (coder.upper - coder.lower) / coder.tiles
    base = coder.indices(x)
    t = coder.tilings
    # a shift of less than 1/T cell in one dimension crosses at most one tiling's boundary
    for k in range(coder.dim):
        y = x.copy()
        y[:, k] += 0.9 * width[k] / t
        shared = (coder.indices(y) == base).sum(axis=1)
        assert shared.min() >= t - 1
        assert shared.mean() > t - 1  # ... and usually none
    # a small shift in every dimension
    y = x + rng.uniform(-0.02, 0.02, size=x.shape) * width
    assert (coder.indices(y) == base).sum(axis=1).mean() >= 0.8 * t
    # more than one cell apart in one dimension: no tiling shares a cell
    for k in range(coder.dim):
        y = x.copy()
        y[:, k] += 1.01 * width[k]
        inside = y[:, k] <= coder.upper[k] - 1.01 * width[k]  # keep away from the edge clip
        assert (coder.indices(y[inside]) == base[inside]).sum() == 0


def test_for_arm_rejects_empty_box():
    with pytest.raises(ValueError, match="lower"):
        TileCoder(np.array([0.0, 1.0]), np.array([1.0, 1.0]), np.array([2, 2]), 2)


# -- a CMAC on the coder ---------------------------------------------------------------------------
def test_tiles_fit_a_smooth_function(coder):
    """A CMAC (one weight per cell, the output the sum of the active ones) trained by least
    mean squares on random states reaches a small held-out error."""

    def f(x):
        return np.sin(x[:, 0]) + np.cos(x[:, 2]) + 0.1 * x[:, 1]

    rng = np.random.default_rng(4)
    weights = np.zeros(coder.size)
    train = random_states(coder, rng, 80000)
    target = f(train)
    rate = 0.5 / coder.tilings
    for cells, y in zip(coder.indices(train), target, strict=True):
        weights[cells] += rate * (y - weights[cells].sum())
    test = random_states(coder, rng, 2000)
    pred = weights[coder.indices(test)].sum(axis=1)
    rms = np.sqrt(np.mean((pred - f(test)) ** 2))
    spread = f(test).std()
    assert spread > 0.9
    assert rms < 0.1 * spread, (rms, spread)


# -- memory accounting -----------------------------------------------------------------------------
def test_memory_bytes_are_the_arrays_per_lane():
    seeds = np.arange(3)
    ahc = AHCAgent(AHCConfig(), LOWER, UPPER, seeds)
    q = QAgent(QConfig(beta=0.5, actions=Q_POS_ACTIONS), LOWER, UPPER, seeds)
    size = ahc.coder.size
    for agent in (ahc, q):
        qu = agent.queue
        per_lane = agent.weights[0].nbytes + qu.idx[0].nbytes + qu.extra[0].nbytes + 8
        assert agent.memory_bytes == per_lane
        assert agent.memory_bytes * len(seeds) == (
            agent.weights.nbytes + qu.idx.nbytes + qu.extra.nbytes + qu.length.nbytes
        )
    # section 3: AHC uses 5 CMACs (V, mu_1, sigma_1, mu_2, sigma_2), Q 22 (11 actions x 2 joints)
    assert ahc.weights.shape[1:] == (5, size)
    assert q.weights.shape[1:] == (2, size, 11)
    assert ahc.weights.dtype == q.weights.dtype == np.float32  # the default precision
    assert ahc.weights[0].nbytes == 5 * size * 4
    assert q.weights[0].nbytes == 22 * size * 4
    # the queue of 5 states is a rounding error next to the weights
    assert ahc.memory_bytes - ahc.weights[0].nbytes < 1024
    assert q.memory_bytes - q.weights[0].nbytes < 1024
    # with the default CMACs: 8 tilings of 7*6*7*6 cells; Table 1 says 672K (AHC), 2048K (Q)
    assert size == 8 * 7 * 6 * 7 * 6
    assert ahc.memory_bytes == 282_808  # 276 KiB, Table 1: 672K
    assert q.memory_bytes == 1_242_264  # 1213 KiB, Table 1: 2048K
    assert ahc.memory_bytes < 672 * 1024 and q.memory_bytes < 2048 * 1024


# -- SplitMix64 streams ----------------------------------------------------------------------------
@nb.njit
def _draw_uniform(state, count):  # pragma: no cover
    out = np.empty((state.shape[0], count))
    for b in range(state.shape[0]):
        for i in range(count):
            out[b, i] = uniform(state, b)
    return out


@nb.njit
def _draw_normal(state, count):  # pragma: no cover
    out = np.empty((state.shape[0], count))
    for b in range(state.shape[0]):
        for i in range(count):
            out[b, i] = normal(state, b)
    return out


@nb.njit
def _draw_lane(state, b, count):  # pragma: no cover
    out = np.empty(count)
    for i in range(count):
        out[i] = uniform(state, b)
    return out


def test_seed_streams_deterministic():
    seeds = np.array([0, 1, 2, 7, 12345])
    a, b = seed_streams(seeds), seed_streams(seeds)
    assert a.dtype == np.uint64 and a.shape == (5,)
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 5
    np.testing.assert_array_equal(_draw_uniform(a, 50), _draw_uniform(b, 50))
    # the caller's seeds are not modified
    np.testing.assert_array_equal(seeds, [0, 1, 2, 7, 12345])


def test_uniform_in_unit_interval_with_right_moments():
    u = _draw_uniform(seed_streams(np.arange(4)), 50000).ravel()
    assert (u >= 0.0).all() and (u < 1.0).all()
    n = len(u)
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / n)
    assert abs(u.var() - 1 / 12) < 0.002
    counts = np.histogram(u, bins=20, range=(0, 1))[0]
    expected = n / 20
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 43.8  # p = 0.001 for 19 degrees of freedom


def test_normal_deviates_have_right_moments():
    z = _draw_normal(seed_streams(np.arange(4)), 50000).ravel()
    n = len(z)
    assert np.isfinite(z).all()
    assert abs(z.mean()) < 5 / np.sqrt(n)
    assert abs(z.std() - 1.0) < 0.01
    assert abs(np.mean(z**3)) < 0.05  # symmetric
    assert abs(np.mean(z**4) - 3.0) < 0.1  # Gaussian tails
    assert abs(np.mean(np.abs(z) < 1.0) - 0.6827) < 0.01


def test_lanes_independent():
    # drawing from one lane leaves the others' states untouched
    state = seed_streams(np.arange(5, 9))
    before = state.copy()
    _draw_lane(state, 1, 10)
    assert state[1] != before[1]
    np.testing.assert_array_equal(np.delete(state, 1), np.delete(before, 1))
    # a lane's stream is the same whatever lanes stand beside it
    alone = _draw_uniform(seed_streams(np.array([6])), 1000)[0]
    batch = _draw_uniform(seed_streams(np.array([5, 6, 7])), 1000)
    np.testing.assert_array_equal(batch[1], alone)
    # neighbouring seeds (lanes seed + k) are uncorrelated, also at small lags
    n = 20000
    u = _draw_uniform(seed_streams(np.arange(4)), n)
    for a in range(4):
        for b in range(a + 1, 4):
            for lag in range(-3, 4):
                x = u[a, max(lag, 0) : n + min(lag, 0)]
                y = u[b, max(-lag, 0) : n - max(lag, 0)]
                assert abs(np.corrcoef(x, y)[0, 1]) < 5 / np.sqrt(n), (a, b, lag)
    # and no lane's stream is a shifted copy of another's
    assert not set(u[0].tolist()) & set(u[1:].ravel().tolist())


def test_three_link_coder_is_hashed_and_keeps_the_tiling_blocks():
    """6-D states (three joints) are hashed into max_cells weights per tiling."""
    cfg = CMACConfig(max_cells=4096)
    lo, hi = np.full(3, -2.6), np.full(3, 2.6)
    coder = TileCoder.for_arm(lo, hi, cfg)
    assert coder.hashed and (coder.cells == 7 * 6 * 7 * 6 * 7 * 6).all()
    assert coder.size == cfg.tilings * 4096
    x = np.random.default_rng(0).uniform(-2.5, 2.5, (500, 6))
    idx = coder.indices(x)
    np.testing.assert_array_equal(idx // 4096, np.broadcast_to(np.arange(cfg.tilings), idx.shape))
    np.testing.assert_array_equal(idx, TileCoder.for_arm(lo, hi, cfg).indices(x))
    near = coder.indices(x + 1e-4)
    assert (idx == near).mean() > 0.99  # a tiny move keeps (almost) every cell
    # hashing spreads the cells over the table: few distinct cells end up sharing a weight
    dense = TileCoder.for_arm(lo, hi, CMACConfig(max_cells=10**6)).indices(x)
    assert len(np.unique(idx)) > 0.9 * len(np.unique(dense))
