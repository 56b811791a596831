"""Tests of the CMAC's tilings over subsets of the state and of its tip inputs.

A group of tilings (``CMACConfig.groups``, Sutton 1996's mixed orders) covers only some
dimensions: its cell must not change when any other dimension does, and must move
exactly like a tiling over those dimensions alone.  Every tiling has its own block of
weights (dense when small, hashed when large), the offsets of a group follow the
displacements 1, 3, 5, ... over its own dimensions, the subsets are the ones named, a
bad group names the key, and the tip inputs are the tip's offset from the destination
in the simulator, the compiled loop and the reference loop alike.
"""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from armrl.errors import ConfigError
from armrl.learn.tiles import CMACConfig, TileCoder, parse_groups, subsets
from armrl.model.scene import load_scene
from armrl.sim import BatchSim

LOWER, UPPER = np.full(3, -2.6), np.full(3, 2.6)
SUTTON = ("triples:3", "pairs:2", "singles:3")


def coder_of(**kwargs) -> TileCoder:
    return TileCoder.for_arm(LOWER, UPPER, CMACConfig(**kwargs))


def states(coder: TileCoder, count: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(coder.lower, coder.upper, (count, coder.dim))


def test_subsets_are_the_named_ones():
    assert subsets("singles", 3) == [(k,) for k in range(6)]
    assert len(subsets("pairs", 3)) == comb(6, 2) and len(subsets("triples", 4)) == comb(8, 3)
    assert subsets("joints", 3) == [(0, 1), (2, 3), (4, 5)]
    assert subsets("angles", 3) == [(0, 2, 4)] and subsets("velocities", 3) == [(1, 3, 5)]
    assert subsets("tip", 3) == [(6, 7)]


def test_sutton_layout_counts_tilings_and_blocks():
    """12 over all 6 variables, 3 per triple, 2 per pair, 3 per single: 12 + 60 + 30 + 18."""
    coder = coder_of(tilings=12, groups=SUTTON, max_cells=8192)
    assert coder.tilings == 12 + 3 * 20 + 2 * 15 + 3 * 6
    covered = coder.dims.sum(axis=1)
    np.testing.assert_array_equal(covered[:12], 6)
    assert (covered[12:72] == 3).all() and (covered[72:102] == 2).all()
    assert (covered[102:] == 1).all()
    # the full tilings (7^3 6^3 cells) are hashed; the small ones are dense and exact
    assert coder.hashed_tilings[:12].all() and not coder.hashed_tilings[12:].any()
    cells = np.where(coder.dims, coder.tiles + 1, 1).prod(axis=1)
    np.testing.assert_array_equal(coder.blocks[12:], cells[12:])
    np.testing.assert_array_equal(coder.base, np.concatenate([[0], np.cumsum(coder.blocks)[:-1]]))
    assert coder.size == coder.blocks.sum()


def test_every_index_falls_in_its_own_block():
    coder = coder_of(tilings=8, groups=SUTTON)
    idx = coder.indices(states(coder, 3000))
    assert (idx >= coder.base).all() and (idx < coder.base + coder.blocks).all()


def test_a_group_ignores_the_dimensions_it_does_not_cover():
    coder = coder_of(tilings=4, groups=("joints:4", "angles:2"))
    x = states(coder, 500, seed=1)
    base = coder.indices(x)
    for k in range(coder.dim):
        y = x.copy()
        y[:, k] = np.random.default_rng(k).uniform(coder.lower[k], coder.upper[k], len(x))
        moved = coder.indices(y) != base
        blind = ~coder.dims[:, k]
        assert not moved[:, blind].any(), k  # no tiling that ignores k moves
        assert moved[:, ~blind].any(axis=0).all(), k  # every tiling that covers k does


def test_a_dense_group_matches_a_coder_of_its_dimensions_alone():
    """The cells of the group over joint 2's angle and velocity are those of a two-variable
    coder over them with the same tilings: same offsets (1, 3), same dense layout."""
    coder = coder_of(tilings=2, groups=("joints:4",))
    x = states(coder, 1000, seed=2)
    alone = TileCoder(coder.lower[2:4], coder.upper[2:4], coder.tiles[2:4], 4)
    group = coder.indices(x)[:, 2 + 4 : 2 + 8]  # after 2 full tilings and joint 1's 4
    np.testing.assert_array_equal(group - coder.base[6:10], alone.indices(x[:, 2:4]) - alone.base)
    np.testing.assert_array_equal(coder.offsets[6:10, 2:4], alone.offsets)
    np.testing.assert_array_equal(coder.offsets[6:10, [0, 1, 4, 5]], 0.0)


def test_group_offsets_are_odd_displacements_over_its_dimensions():
    coder = coder_of(tilings=8, groups=("triples:4",))
    t0 = 8  # the first triple, (0, 1, 2), has tilings 8..11
    expect = ((np.arange(4)[:, None] * np.array([1, 3, 5])) % 4) / 4
    np.testing.assert_array_equal(coder.offsets[t0 : t0 + 4, :3], expect)


def test_a_hashed_group_is_deterministic_and_spread():
    coder = coder_of(tilings=1, groups=("velocities:4",), max_cells=64)  # 6^3 > 64
    assert coder.hashed_tilings[1:].all() and (coder.blocks[1:] == 64).all()
    x = states(coder, 2000, seed=3)
    idx = coder.indices(x)
    np.testing.assert_array_equal(idx, coder_of(tilings=1, groups=("velocities:4",),
                                                max_cells=64).indices(x))  # fmt: skip
    local = idx[:, 1:] - coder.base[1:]
    assert len(np.unique(local[:, 0])) > 0.8 * 64  # the hash fills most of the block


def test_no_groups_keeps_the_paper_coding():
    """Without groups the layout is T equal blocks, as before mixed orders existed."""
    coder = coder_of()
    assert coder.full == coder.dim == 6 and not coder.tip_inputs
    np.testing.assert_array_equal(coder.base, np.arange(8) * 8192)
    assert coder.dims.all()


@pytest.mark.parametrize(
    "bad", [("quads:2",), ("pairs",), ("pairs:0",), ("pairs:65",), ("pairs:x",)]
)
def test_bad_groups_name_the_key(bad):
    with pytest.raises(ConfigError, match="groups"):
        CMACConfig(groups=bad)


def test_parse_groups():
    assert parse_groups(SUTTON) == [("triples", 3), ("pairs", 2), ("singles", 3)]


def test_tip_inputs_are_the_tips_offset_from_the_destination():
    scene = load_scene("three_link")
    coder = TileCoder.for_arm(scene.arm.lower, scene.arm.upper, CMACConfig(groups=("tip:4",)))
    assert coder.tip_inputs and coder.dim == 8 and coder.full == 6
    assert not coder.dims[:8, 6:].any() and coder.dims[8:, 6:].all()
    assert not coder.dims[8:, :6].any()
    for backend in ("numba", "pinocchio"):
        sim = BatchSim(scene, 5, "torque", backend=backend)
        sim.q[:] = np.random.default_rng(4).uniform(-2, 2, (5, 3))
        obs = sim.observation(tip=True)
        np.testing.assert_array_equal(obs[:, :6], sim.observation())
        np.testing.assert_allclose(obs[:, 6:], sim.end_effector() - scene.goal, atol=1e-12)


@pytest.mark.parametrize("name", ["ahc-tor", "q-pos"])
def test_fill_counts_the_weights_learning_moved(name):
    """An untrained learner's tables are empty; training fills part of each hashed block,
    and the summary of a run reports it."""
    from armrl.train.presets import preset
    from armrl.train.trainer import Trainer

    trainer = Trainer(preset(name, scene="three_link", trials=60, seeds=2))
    assert trainer.agent.fill().shape == (2, trainer.agent.coder.tilings)
    assert (trainer.agent.fill() == 0).all()
    trainer.run_cycle()
    fill = trainer.agent.fill()
    assert (fill > 0).all() and (fill < 0.5).all()
    # every weight the last step's cells hold was moved if learning touched them
    touched = trainer.agent.touched()
    assert touched.sum() == round((fill * trainer.agent.coder.blocks).sum())
