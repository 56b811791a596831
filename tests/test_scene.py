"""Tests of scene loading (:func:`armrl.load_scene`) and of the default scene's design.

Every fault a user can make in a scene file must raise :class:`armrl.SceneError`
with a message naming the file and the offending key; the packaged
``scenes/paper.toml`` must load from any working directory and keep the promises
its design makes (docs/scene.md): both inverse-kinematics solutions of the
destination are free and within the limits, and the obstacles really are in
the way of a good share of straight joint-space paths.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w

import armrl
from armrl.config import read_toml
from armrl.model.scene import DEFAULT_SCENE, data_path, scene_from_table
from armrl.sim import BatchSim, sample_starts

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from design_scene import straight_path_collides  # noqa: E402

from armrl.tools.report import ik_solutions as ik_two_link  # noqa: E402

URDF = data_path("urdf", "two_link.urdf")


@pytest.fixture(scope="module")
def default_table() -> dict:
    """The packaged scene's table, with the URDF as an absolute path."""
    table = read_toml(DEFAULT_SCENE)
    table["urdf"] = str(URDF)
    return table


@pytest.fixture(scope="module")
def scene() -> armrl.Scene:
    return armrl.load_scene()


def write(tmp_path: Path, table: dict, name: str = "scene.toml") -> Path:
    path = tmp_path / name
    path.write_bytes(tomli_w.dumps(table).encode())
    return path


# -- the packaged scene -------------------------------------------------------------------------
def test_default_scene_loads_from_any_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scene = armrl.load_scene()
    assert scene.path == DEFAULT_SCENE and scene.path.is_file()
    assert scene.config.name == "paper"
    assert [o.name for o in scene.obstacles] == ["pillar", "post", "wall"]
    assert scene.arm.joint_names == ["joint1", "joint2"]
    np.testing.assert_array_equal(scene.goal, [0.55, 0.45])
    assert scene.control_period == pytest.approx(0.05)
    # and the environment built on it
    env = armrl.ArmEnv()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,)


def test_default_scene_values_match_the_paper(scene):
    cfg = scene.config
    assert (cfg.pd.k1, cfg.pd.k2) == (100.0, 3.0)  # Eq. 7
    assert cfg.sim.max_steps == 100  # "each trial consists of at most 100 steps"
    rc = cfg.reward
    assert (rc.goal, rc.goal_slow, rc.collision_gain, rc.collision_floor) == (
        0.5,
        0.5,
        0.025,
        -0.30,
    )
    assert (rc.speed_limit, rc.speed_penalty) == (10.0, -0.05)


def test_scene_file_with_relative_urdf_loads_from_elsewhere(tmp_path, monkeypatch, default_table):
    """A relative ``urdf`` is resolved against the scene file, not the working directory."""
    folder = tmp_path / "scenes"
    folder.mkdir()
    (tmp_path / "arm.urdf").write_bytes(URDF.read_bytes())
    table = dict(default_table, urdf="../arm.urdf")
    path = write(folder, table)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    scene = armrl.load_scene(path)
    assert scene.arm.path.resolve() == (tmp_path / "arm.urdf").resolve()


def test_urdf_override(default_table, tmp_path):
    table = dict(default_table, urdf="does-not-exist.urdf")
    scene = armrl.load_scene(write(tmp_path, table), urdf=URDF)
    assert scene.arm.path == URDF


# -- bad scene files ----------------------------------------------------------------------------
def _set(table: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for key in keys[:-1]:
        table = table.setdefault(key, {})
    table[keys[-1]] = value


def _delete(table: dict, dotted: str) -> None:
    keys = dotted.split(".")
    for key in keys[:-1]:
        table = table[key]
    del table[keys[-1]]


BAD_VALUES = [
    # (dotted key to set, value, text the message must contain)
    ("colour", "red", "colour"),
    ("sim.dtt", 0.01, "sim.dtt"),
    ("pd.k3", 1.0, "pd.k3"),
    ("reward.goal_bonus", 1.0, "reward.goal_bonus"),
    ("sim.dt", "fast", "sim.dt"),
    ("sim.dt", True, "sim.dt"),
    ("sim.dt", -0.005, "sim.dt"),
    ("sim.dt", 0.0, "sim.dt"),
    ("sim.dt", float("nan"), "sim.dt"),
    ("sim.max_speed", float("inf"), "sim.max_speed"),
    ("sim.substeps", 2.5, "sim.substeps"),
    ("sim.substeps", 0, "sim.substeps"),
    ("sim.max_steps", "100", "sim.max_steps"),
    ("sim.gravity", [0.0, 0.0], "sim.gravity"),
    ("pd.k1", -100.0, "pd.k1"),
    ("pd.k2", [3.0], "pd.k2"),
    ("goal.position", [0.55], "goal.position"),
    ("goal.position", ["a", "b"], "goal.position[0]"),
    ("goal.tolerance", 0.0, "goal.tolerance"),
    ("reward.collision_floor", 0.3, "reward.collision_floor"),
    ("name", 3, "name"),
    ("urdf", 3, "urdf"),
    ("sim", 5, "sim"),
]


@pytest.mark.parametrize(("key", "value", "text"), BAD_VALUES)
def test_bad_value_names_the_key(tmp_path, default_table, key, value, text):
    table = copy.deepcopy(default_table)
    _set(table, key, value)
    path = write(tmp_path, table)
    with pytest.raises(armrl.SceneError) as info:
        armrl.load_scene(path)
    assert text in str(info.value)
    assert str(path) in str(info.value)


def test_unknown_key_lists_the_known_ones(tmp_path, default_table):
    table = copy.deepcopy(default_table)
    table["sim"]["dtt"] = 0.01
    with pytest.raises(armrl.SceneError, match=r"sim\.dtt: unknown key") as info:
        armrl.load_scene(write(tmp_path, table))
    assert "dt" in str(info.value).split("known keys:")[1]


def _obstacle_table(**kwargs) -> dict:
    return {"name": "x", "kind": "circle", "center": [-0.5, -0.5], **kwargs}


BAD_OBSTACLES = [
    # (obstacles list, text the message must contain)
    ([_obstacle_table()], "obstacles[0].radius"),
    ([_obstacle_table(radius=0.1), _obstacle_table(kind="box")], "obstacles[1].size"),
    ([_obstacle_table(kind="box", size=[0.1, 0.1], radius=0.1)], "obstacles[0].size"),
    ([_obstacle_table(radius=0.1, size=[0.1, 0.1])], "obstacles[0].radius"),
    ([_obstacle_table(radius=-0.1)], "obstacles[0].radius"),
    ([_obstacle_table(kind="box", size=[0.1, 0.0])], "obstacles[0].size"),
    ([_obstacle_table(kind="triangle", radius=0.1)], "obstacles[0].kind"),
    ([_obstacle_table(radius=0.1, colour="red")], "obstacles[0].colour"),
    ([_obstacle_table(radius=0.1, center=[1.0])], "obstacles[0].center"),
    ([_obstacle_table(radius=0.1, center=[float("nan"), 0.0])], "obstacles[0].center[0]"),
    ([_obstacle_table(kind="box", size=[0.1, 0.1], angle=float("inf"))], "obstacles[0].angle"),
    (
        [_obstacle_table(radius=0.1), _obstacle_table(radius=0.1, center=[0.5, -0.5])],
        "obstacles: duplicate names",
    ),
    ([_obstacle_table(radius=0.1, center=[0.55, 0.45])], "obstacles[0]"),  # covers the goal
    ([_obstacle_table(radius=0.1, center=[0.62, 0.5])], "obstacles[0]"),  # within tolerance
    ([_obstacle_table(kind="box", size=[0.4, 0.2], center=[0.1, 0.0])], "obstacles[0]"),  # base
    (
        [_obstacle_table(radius=0.1), _obstacle_table(name="y", radius=0.05, center=[0.0, 0.0])],
        "obstacles[1]",
    ),  # covers the base
]


@pytest.mark.parametrize(("obstacles", "text"), BAD_OBSTACLES)
def test_bad_obstacle_names_the_key(tmp_path, default_table, obstacles, text):
    table = copy.deepcopy(default_table)
    table["obstacles"] = obstacles
    path = write(tmp_path, table)
    with pytest.raises(armrl.SceneError) as info:
        armrl.load_scene(path)
    assert text in str(info.value)
    assert str(path) in str(info.value)


def test_covering_messages_say_what_is_covered(tmp_path, default_table):
    table = copy.deepcopy(default_table)
    table["obstacles"] = [_obstacle_table(name="blob", radius=0.1, center=[0.55, 0.45])]
    with pytest.raises(armrl.SceneError, match=r"obstacles\[0\] \('blob'\) covers the goal"):
        armrl.load_scene(write(tmp_path, table))
    table["obstacles"] = [_obstacle_table(name="blob", radius=0.1, center=[0.0, 0.05])]
    with pytest.raises(armrl.SceneError, match=r"\('blob'\) covers the arm's base"):
        armrl.load_scene(write(tmp_path, table))


def test_obstacle_just_clear_of_goal_and_base_is_accepted(tmp_path, default_table):
    table = copy.deepcopy(default_table)
    tol = table["goal"]["tolerance"]
    table["obstacles"] = [
        _obstacle_table(name="by_goal", radius=0.1, center=[0.55 + 0.1 + tol + 1e-3, 0.45]),
        _obstacle_table(name="by_base", kind="box", size=[0.2, 0.2], center=[0.0, -0.101]),
    ]
    scene = armrl.load_scene(write(tmp_path, table))
    assert [o.name for o in scene.obstacles] == ["by_goal", "by_base"]


def test_unnamed_obstacles_get_distinct_names(tmp_path, default_table):
    table = copy.deepcopy(default_table)
    table["obstacles"] = [
        {"kind": "circle", "center": [-0.5, -0.5], "radius": 0.1},
        {"kind": "circle", "center": [-0.5, 0.5], "radius": 0.1},
    ]
    scene = armrl.load_scene(write(tmp_path, table))
    assert [o.name for o in scene.obstacles] == ["obstacle0", "obstacle1"]


@pytest.mark.parametrize("goal", [[2.0, 0.0], [0.0, -1.06], [0.8, 0.8]])
def test_goal_outside_the_reachable_annulus(tmp_path, default_table, goal):
    table = copy.deepcopy(default_table)
    table["goal"]["position"] = goal
    table["obstacles"] = []
    path = write(tmp_path, table)
    with pytest.raises(armrl.SceneError, match="goal.position") as info:
        armrl.load_scene(path)
    assert "reachable annulus" in str(info.value) and str(path) in str(info.value)


def test_goal_at_the_rim_is_accepted(tmp_path, default_table):
    table = copy.deepcopy(default_table)
    table["goal"]["position"] = [0.0, -1.02]  # 2 cm beyond the 1 m reach, within tolerance
    table["obstacles"] = []
    scene = armrl.load_scene(write(tmp_path, table))
    assert np.linalg.norm(scene.goal) == pytest.approx(1.02)


def test_goal_in_the_inner_hole(tmp_path):
    """An arm with unequal links cannot reach near its base."""
    urdf = URDF.read_text().replace(
        '<origin xyz="0.5 0 0" rpy="0 0 0"/>\n    <axis',
        '<origin xyz="0.7 0 0" rpy="0 0 0"/>\n    <axis',
        1,
    )
    assert urdf != URDF.read_text()
    (tmp_path / "long.urdf").write_text(urdf)
    inner, outer = armrl.load_arm(tmp_path / "long.urdf").reach()
    assert inner == pytest.approx(0.2) and outer == pytest.approx(1.2)
    table = {"urdf": "long.urdf", "goal": {"position": [0.1, 0.05], "tolerance": 0.05}}
    with pytest.raises(armrl.SceneError, match="goal.position"):
        armrl.load_scene(write(tmp_path, table))
    table["goal"]["position"] = [0.6, 0.3]
    assert armrl.load_scene(write(tmp_path, table)).arm.reach() == (inner, outer)


def test_malformed_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\n[sim\ndt = 0.005\n')
    with pytest.raises(armrl.SceneError, match="invalid TOML") as info:
        armrl.load_scene(path)
    assert str(path) in str(info.value)


def test_not_utf8(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b'name = "\xff\xfe"\n')
    with pytest.raises(armrl.SceneError) as info:
        armrl.load_scene(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(armrl.SceneError, match="file not found") as info:
        armrl.load_scene(path)
    assert str(path) in str(info.value)


def test_missing_urdf_key(tmp_path, default_table):
    table = copy.deepcopy(default_table)
    _delete(table, "urdf")
    path = write(tmp_path, table)
    with pytest.raises(armrl.SceneError, match="urdf: required key is missing") as info:
        armrl.load_scene(path)
    assert str(path) in str(info.value)


def test_missing_urdf_file_is_a_urdf_error(tmp_path, default_table):
    table = dict(default_table, urdf="missing.urdf")
    with pytest.raises(armrl.URDFError, match="missing.urdf"):
        armrl.load_scene(write(tmp_path, table))


def test_scene_error_is_a_value_error():
    assert issubclass(armrl.SceneError, ValueError)


def test_table_without_file_names_scene(default_table):
    table = copy.deepcopy(default_table)
    table["sim"]["dt"] = -1.0
    with pytest.raises(armrl.SceneError, match=r"^scene: sim\.dt"):
        scene_from_table(table)


# -- the default scene's design promises --------------------------------------------------------
def test_ik_solutions_are_free_and_within_limits(scene):
    ik = ik_two_link(scene)
    assert ik.shape == (2, 2)
    np.testing.assert_allclose(scene.arm.end_effector(ik), [scene.goal, scene.goal], atol=1e-12)
    assert abs(ik[0, 1] - ik[1, 1]) > 1.0  # elbow up and elbow down, genuinely different
    assert ((ik > scene.arm.lower) & (ik < scene.arm.upper)).all()
    sim = BatchSim(scene)
    assert not sim.in_collision(ik).any()
    # with some room to spare: the whole goal neighbourhood about each solution is free
    for q in ik:
        around = q + np.random.default_rng(0).uniform(-0.02, 0.02, size=(50, 2))
        assert not sim.in_collision(around).any()


def test_obstacles_block_straight_paths(scene):
    sim = BatchSim(scene)
    starts = sample_starts(sim, np.random.default_rng(0), 400)
    ik = ik_two_link(scene)
    blocked = straight_path_collides(sim, starts, ik[0]) & straight_path_collides(
        sim, starts, ik[1]
    )
    assert blocked.mean() > 0.20
    # ... but not everywhere: some starts see a free straight path
    assert blocked.mean() < 0.9


def test_straight_path_helper_resolution(scene):
    """The 60 samples of tools/design_scene.py resolve the paths as a dense check does."""
    sim = BatchSim(scene)
    starts = sample_starts(sim, np.random.default_rng(1), 100)
    q1 = ik_two_link(scene)[0]
    coarse = straight_path_collides(sim, starts, q1)
    dense = straight_path_collides(
        sim, starts, q1, samples=591
    )  # every 10th sample is a coarse one
    assert not (coarse & ~dense).any()  # the samples lie on the path
    assert (coarse == dense).mean() >= 0.97
    assert not straight_path_collides(sim, q1 + np.array([[0.05, -0.05]]), q1)[0]
