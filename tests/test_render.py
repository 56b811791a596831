"""``render_mode="rgb_array"``: the frames of ArmEnv, ArmVectorEnv and the SB3 VecEnv."""

from __future__ import annotations

import copy
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import armrl
from armrl.envs import ArmEnv, ArmVectorEnv
from armrl.envs.render import FrameRenderer

CRIMSON = np.array([220, 20, 60])  # the end effector's mark


@pytest.fixture(scope="module")
def scene() -> armrl.Scene:
    return armrl.load_scene()


def tip_pixel(frame: np.ndarray) -> np.ndarray:
    """(column, row) of the centre of the end effector's mark in ``frame``."""
    rows, cols = np.nonzero(np.abs(frame.astype(int) - CRIMSON).sum(axis=-1) < 60)
    assert rows.size > 10, "no end-effector mark in the frame"
    return np.array([cols.mean(), rows.mean()])


def test_the_end_effector_is_drawn_where_pinocchio_puts_it(scene):
    renderer = FrameRenderer(scene, size=(400, 400))
    _, outer = scene.arm.reach()
    low = scene.arm.base_xy - 1.1 * outer  # the frame spans the reach and a tenth more
    rng = np.random.default_rng(3)
    for q in rng.uniform(-2.5, 2.5, (5, scene.arm.n_joints)):
        frame = renderer.frame(q, steps=7)
        assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
        x, y = (scene.arm.end_effector(q) - low) / (2.2 * outer) * 400
        assert np.abs(tip_pixel(frame) - [x, 400 - y]).max() < 2.0


def test_a_frame_shows_only_the_arm_over_the_scene(scene):
    renderer = FrameRenderer(scene)
    q = np.array([0.3, -1.2])
    first = renderer.frame(q, steps=0)
    assert np.array_equal(renderer.frame(q, steps=0), first)  # no trace of earlier frames
    moved = renderer.frame(q + [1.5, 0.0], steps=0)
    changed = np.abs(moved.astype(int) - first).sum(axis=-1) > 0
    assert 0.002 < changed.mean() < 0.2  # the links moved; the scene did not
    assert np.array_equal(renderer.frame(q, steps=0), first)
    assert not np.array_equal(renderer.frame(q, steps=1), first)  # the step count is written


def test_arm_env_renders_rgb_arrays_and_passes_gymnasiums_checks(scene):
    env = gymnasium.make("armrl/TwoLinkReach-v0", render_mode="rgb_array", control="position")
    assert env.metadata["render_fps"] == pytest.approx(20.0)  # 0.005 s x 10 substeps a frame
    check_env(env.unwrapped)  # with its render checks
    env.reset(seed=4)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    tip = env.unwrapped.sim.tip()[0]
    _, outer = scene.arm.reach()
    x, y = (tip - scene.arm.base_xy + 1.1 * outer) / (2.2 * outer) * 480
    assert np.abs(tip_pixel(frame) - [x, 480 - y]).max() < 2.0
    plain = gymnasium.make("armrl/TwoLinkReach-v0")
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None
    for cls in (ArmEnv, ArmVectorEnv):
        with pytest.raises(ValueError, match="'depth_array' is not supported: None or 'rgb_array'"):
            cls(render_mode="depth_array")


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_each_lane_renders_as_the_arm_env_of_its_seed(scene, mode):
    """Across trial ends and restarts: lane i's frames are those of ``SyncVectorEnv``'s
    ``ArmEnv`` i, in either autoreset mode."""
    lanes, seed = 3, 11
    vec = gymnasium.make_vec("armrl/TwoLinkReach-v0", num_envs=lanes, render_mode="rgb_array",
                             control="torque", autoreset_mode=mode)  # fmt: skip
    assert vec.metadata["render_fps"] == pytest.approx(20.0)
    with pytest.raises(RuntimeError, match="reset"):
        vec.render()
    envs = SyncVectorEnv(
        [lambda: ArmEnv(scene, "torque", render_mode="rgb_array") for _ in range(lanes)],
        autoreset_mode=AutoresetMode(mode),
    )
    vec.reset(seed=seed)
    envs.reset(seed=seed)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(40):
        actions = rng.uniform(-1, 1, (lanes, scene.arm.n_joints)).astype(np.float32)
        _, _, terminated, truncated, _ = vec.step(actions)
        envs.step(actions)
        ended += int((terminated | truncated).sum())
        frames = vec.render()
        assert len(frames) == lanes
        for frame, theirs in zip(frames, envs.render(), strict=True):
            assert np.array_equal(frame, theirs)
    assert ended >= 5  # the frames were compared across several restarts


def test_an_env_that_rendered_can_be_copied(scene):
    env = ArmVectorEnv(2, scene, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    twin = copy.deepcopy(env)  # matplotlib's canvas does not copy: it is made again
    for a, b in zip(twin.render(), first, strict=True):
        assert np.array_equal(a, b)
    single = ArmEnv(scene, render_mode="rgb_array")
    single.reset(seed=1)
    assert np.array_equal(copy.deepcopy(single).render(), single.render())
    env.close()
    assert np.array_equal(env.render()[0], first[0])  # made again after close


def test_record_video_writes_a_trial(tmp_path):
    pytest.importorskip("moviepy")  # in the test extra: Gymnasium's RecordVideo needs it
    from gymnasium.wrappers import RecordVideo
    from moviepy import VideoFileClip

    env = RecordVideo(
        gymnasium.make("armrl/TwoLinkReach-v0", render_mode="rgb_array", control="position"),
        str(tmp_path / "videos"),
        episode_trigger=lambda episode: True,
    )
    env.reset(seed=2)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.array([0.4, -0.4], dtype=np.float32))
        steps, done = steps + 1, terminated or truncated
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    with VideoFileClip(str(video)) as clip:
        assert clip.size == [480, 480]
        # a frame for the start and one for each step
        assert clip.duration == pytest.approx((steps + 1) / 20.0, abs=0.1)


def test_sb3_vec_env_tiles_the_lanes_frames(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env.base_vec_env import tile_images

    from armrl.sb3 import make_vec_env

    env = make_vec_env(4, seed=1, render_mode="rgb_array", control="position")
    env.reset()
    env.step(np.zeros((4, 2), dtype=np.float32))
    images = env.get_images()
    assert len(images) == 4 and all(image.shape == (480, 480, 3) for image in images)
    picture = env.render()
    assert picture.shape == (960, 960, 3) and np.array_equal(picture, tile_images(images))
    pytest.importorskip("moviepy")
    from moviepy import VideoFileClip
    from stable_baselines3.common.vec_env import VecVideoRecorder

    recorder = VecVideoRecorder(env, str(tmp_path), lambda step: step == 0, video_length=10)
    assert recorder.frames_per_sec == pytest.approx(20.0)  # a frame a control step
    recorder.reset()
    for _ in range(10):
        recorder.step(np.zeros((4, 2), dtype=np.float32))
    recorder.close()
    (video,) = tmp_path.glob("*.mp4")
    with VideoFileClip(str(video)) as clip:
        assert clip.size == [960, 960] and clip.duration == pytest.approx(11 / 20.0, abs=0.1)
    plain = make_vec_env(2)
    plain.reset()
    assert plain.get_images() == [None, None]
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


def test_the_environments_import_without_matplotlib():
    code = "import sys, armrl.envs; sys.exit('matplotlib' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
