"""``armrl scene make`` (:mod:`armrl.tools.scenemake`, issue 14): a scene fitted to any
planar arm armrl loads.

On the packaged two- and three-link arms, generated four- and five-link arms, PyBullet's
bundled ``TwoJointRobot_w_fixedJoints.urdf`` (fixed joints mid-chain, box links) and
``pendulum5.urdf`` (five continuous joints, vertical, effort 0) and example-robot-data's
``double_pendulum_simple.urdf`` (vertical plane, effort 0, no limits), each scene is
checked here with armrl's own tools, independently of the measurements the tool writes:

- it loads (``load_scene``) and is the same file for the same seed;
- its destination is reached by every IK representative (Pinocchio's end effector), in
  two branches where the arm has them: elbow up and elbow down for two links, the exact
  solution circle for three, a finer grid for four;
- from at least 30 % of collision-free starts (``armrl.sim.starts``) the straight joint-space
  paths to every representative collide (coal), while the representatives are free;
- its time step is inside the stability bound of Eq. 7 on the arm's mass matrix, and the
  PD law holds the arm without a blow-up;
- an effort-0 arm gets ``sim.max_torque``, above twice the arm's gravity torque, printed.

It takes seconds per arm (printed with ``-s``).
"""

from __future__ import annotations

import math
import sysconfig
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet_data
import pytest

from armrl.cli import main
from armrl.model.scene import load_scene
from armrl.sim import BLOWUP, BatchSim, sample_starts
from armrl.tools import scenemake

ERD = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data/robots"
ARMS = {
    "two_link": "two_link",
    "three_link": "three_link",
    "four_link": 4,
    "five_link": 5,
    "two_joint_robot": Path(pybullet_data.getDataPath()) / "TwoJointRobot_w_fixedJoints.urdf",
    "pendulum5": Path(pybullet_data.getDataPath()) / "pendulum5.urdf",
    "double_pendulum_simple": ERD / "double_pendulum_description/urdf/double_pendulum_simple.urdf",
}
BRANCHES = {"five_link": 1, "pendulum5": 1}  # their solutions are one connected family
SECONDS: dict[str, float] = {}


def _urdf(name: str, folder: Path) -> str:
    arm = ARMS[name]
    if isinstance(arm, int):  # generated: armrl urdf make --links N
        path = folder / f"{name}.urdf"
        assert main(["urdf", "make", "--links", str(arm), "-o", str(path)]) == 0
        return str(path)
    if isinstance(arm, Path) and not arm.is_file():
        pytest.skip(f"{arm} is not installed")
    return str(arm)


@pytest.fixture(scope="module", params=sorted(ARMS))
def made(request, tmp_path_factory):
    name = request.param
    folder = tmp_path_factory.mktemp(name)
    urdf = _urdf(name, folder)
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damping ignored, limits "0 0" taken as none
        result = scenemake.make_scene(urdf, folder / "scene.toml", seed=1)
        scene = load_scene(folder / "scene.toml")
    SECONDS[name] = time.perf_counter() - started
    print(f"\narmrl scene make {name}: {SECONDS[name]:.1f} s")
    return name, urdf, result, scene


def test_the_scene_is_an_ordinary_scene_file_with_its_reasons(made):
    name, _, result, scene = made
    text = result.path.read_text()
    assert tomllib.loads(text)["goal"]["position"] == list(scene.goal)
    comments = [line for line in text.splitlines() if line.startswith("#")]
    for word in ("2/sqrt(lambda_max)", "slowest PD pole", "branch", "Measured", "agent.cmac"):
        assert any(word in line for line in comments), word
    assert len(scene.obstacles) >= 2 and {o.kind for o in scene.obstacles} == {"circle", "box"}
    assert SECONDS[name] < 60, f"scene make took {SECONDS[name]:.1f} s"


@pytest.mark.parametrize("name", ["two_link", "four_link", "double_pendulum_simple"])
def test_the_same_seed_writes_the_same_file(name, tmp_path):
    urdf = _urdf(name, tmp_path)
    texts = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed, folder in ((1, "a"), (1, "b"), (2, "c")):
            (tmp_path / folder).mkdir()
            out = tmp_path / folder / "scene.toml"
            texts.append(scenemake.make_scene(urdf, out, seed=seed).path.read_text())
    assert texts[0] == texts[1]
    assert texts[2] != texts[0]


def _elbow(arm, q: np.ndarray) -> float:
    """The sign of the turn from link 1 to link 2 (elbow up or down), from Pinocchio."""
    _, pos = arm.joint_frames(q)
    a, b = pos[1, :2] - pos[0, :2], arm.end_effector(q) - pos[1, :2]
    return float(np.sign(a[0] * b[1] - a[1] * b[0]))


def _circle_components(arm, goal: np.ndarray, reps: np.ndarray, res: int = 20000) -> list:
    """For a three-link arm with links along x: the exact solution set over the last link's
    angle, both elbow sheets, joined where they meet; the component of each representative."""
    _, pos = arm.joint_frames(np.zeros(3))
    l1, l2 = (np.linalg.norm(pos[k + 1, :2] - pos[k, :2]) for k in (0, 1))
    l3 = np.linalg.norm(arm.end_effector(np.zeros(3)) - pos[2, :2])
    phi = np.linspace(-np.pi, np.pi, res, endpoint=False)
    w = goal - arm.base_xy - l3 * np.stack([np.cos(phi), np.sin(phi)], 1)
    c2 = (np.sum(w * w, 1) - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    lo, hi = arm.lower + scenemake.MARGIN, arm.upper - scenemake.MARGIN
    labels, sheets = -np.ones((2, res), dtype=int), []  # runs of valid angles, per sheet
    for s, sign in enumerate((1, -1)):
        q2 = sign * np.arccos(np.clip(c2, -1, 1))
        q1 = np.arctan2(w[:, 1], w[:, 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        q = np.stack([q1, q2, phi - q1 - q2], 1)
        q = (q + np.pi) % (2 * np.pi) - np.pi
        sheets.append(q)
        ok = (np.abs(c2) <= 1) & (q >= lo).all(1) & (q <= hi).all(1)
        run = np.cumsum(ok & ~np.roll(ok, 1))  # runs of valid angles on the circle
        labels[s] = np.where(ok, run + 100 * s, -1)
        if ok[0] and ok[-1]:
            labels[s][labels[s] == labels[s][-1]] = labels[s][0]
    for k in np.flatnonzero((labels >= 0).all(0) & (np.abs(c2) > 1 - 1e-3)):  # sheets meet
        labels[labels == labels[1, k]] = labels[0, k]
    both, out = np.stack(sheets), []
    for r in reps:
        err = np.abs(both - r).max(-1)
        s, k = np.unravel_index(err.argmin(), err.shape)
        assert err[s, k] < 1e-2  # the representative lies on the exact solution set
        out.append(int(labels[s, k]))
    return out


def test_the_destination_is_reached_in_two_branches_where_the_arm_has_them(made):
    name, _, result, scene = made
    arm, dest = scene.arm, result.destination
    reps = dest.solutions
    assert np.abs(arm.end_effector(reps) - scene.goal).max() < 1e-3 * arm.reach()[1]
    assert ((reps >= arm.lower) & (reps <= arm.upper)).all()
    inner, outer = arm.reach()
    assert inner < np.linalg.norm(scene.goal - arm.base_xy) < outer
    assert dest.branches == BRANCHES.get(name, 2), dest.tried
    if dest.branches < 2:
        assert f"in 1 branch(es) of [{dest.sizes[0]}]" in " ".join(result.path.read_text().split())
        return
    one, two = (reps[dest.branch == b] for b in (0, 1))
    if arm.n_joints == 2:  # elbow up and elbow down
        assert _elbow(arm, one[0]) == -_elbow(arm, two[0]) != 0
    elif name == "three_link":  # the exact solution circle
        parts = _circle_components(arm, scene.goal, reps)
        assert len({parts[k] for k in np.flatnonzero(dest.branch == 0)}) == 1
        assert not {parts[k] for k in np.flatnonzero(dest.branch == 0)} & {
            parts[k] for k in np.flatnonzero(dest.branch == 1)
        }
    else:  # a grid four times finer keeps the two branches apart
        chain = scenemake.Chain.from_arm(arm, 1.0, 1.0)
        q, label = scenemake.solution_set(chain, scene.goal, cells=400_000)
        part = [label[np.abs(chain.diff(q, r)).max(1).argmin()] for r in reps]
        assert {part[k] for k in np.flatnonzero(dest.branch == 0)}.isdisjoint(
            {part[k] for k in np.flatnonzero(dest.branch == 1)}
        )


def test_straight_paths_from_a_third_of_the_starts_collide_and_the_solutions_are_free(made):
    name, _, result, scene = made
    arm, reps, checker = scene.arm, result.destination.solutions, scene.checker()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the Pinocchio backend for non-cylinder arms
        sim = BatchSim(scene)
    count = 600 if len(reps) <= 2 else 400
    starts = sample_starts(sim, np.random.default_rng(99), count)
    assert not checker.any_collision(np.ascontiguousarray(reps)).any()
    assert min(checker.distances(r).min() for r in reps) > 0
    t = np.linspace(0, 1, 150)[None, :, None]
    blocked = np.ones(count, dtype=bool)
    for r in reps:
        d = r - starts
        d = np.where(arm.continuous, (d + np.pi) % (2 * np.pi) - np.pi, d)
        q = (starts[:, None] + t * d[:, None]).reshape(-1, arm.n_joints)
        q = np.where(arm.continuous, (q + np.pi) % (2 * np.pi) - np.pi, q)
        hit = checker.any_collision(np.ascontiguousarray(q)) | (
            (q < arm.lower) | (q > arm.upper)
        ).any(1)
        blocked &= hit.reshape(count, -1).any(1)
    print(f"\n{name}: straight paths blocked from {blocked.mean():.1%} of {count} starts")
    assert blocked.mean() >= 0.30


def test_the_time_step_is_inside_the_stability_bound_of_eq7(made):
    name, _, _, scene = made
    arm, cfg = scene.arm, scene.config
    k1, k2, dt = cfg.pd.k1, cfg.pd.k2, cfg.sim.dt
    model, data = arm.model, arm.model.createData()
    rng = np.random.default_rng(7)
    worst_w2 = worst_mu = 0.0
    for q in rng.uniform(arm.lower, arm.upper, (300, arm.n_joints)):
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T
        k = k1 * np.eye(arm.n_joints) + pin.computeGeneralizedGravityDerivatives(model, data, q)
        worst_w2 = max(worst_w2, np.linalg.eigvals(np.linalg.solve(m, k)).real.max())
        worst_mu = max(worst_mu, 1 / np.linalg.eigvalsh(m)[0])
    assert dt < 2 / math.sqrt(worst_w2)
    assert worst_w2 * dt**2 + 2 * k2 * worst_mu * dt < 4  # with the damping
    assert cfg.sim.substeps * dt == pytest.approx(0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = BatchSim(scene, batch=16, mode="position")
    sim.set_state(np.arange(16), sample_starts(sim, np.random.default_rng(3), 16))
    for _ in range(10):  # Eq. 7 holding the arm where it is
        assert not (sim.step(np.zeros((16, arm.n_joints))).event == BLOWUP).any()


def test_an_arm_without_torque_limits_gets_max_torque(made, capsys):
    name, urdf, result, scene = made
    arm, cfg = scene.arm, scene.config
    if not (result.arm.effort <= 0).any():
        assert cfg.sim.max_torque is None and "max_torque" not in result.path.read_text()
        return
    assert cfg.sim.max_torque == result.dynamics.max_torque > 0
    assert (arm.effort == cfg.sim.max_torque).all()
    model, data = arm.model, arm.model.createData()
    grid = np.linspace(-np.pi, np.pi, 73)
    qs = np.array(np.meshgrid(*[grid] * min(arm.n_joints, 2))).reshape(min(arm.n_joints, 2), -1)
    worst = 0.0
    for q in qs.T:
        full = np.zeros(arm.n_joints)
        full[: len(q)] = q
        worst = max(worst, np.abs(pin.computeGeneralizedGravity(model, data, full)).max())
    assert cfg.sim.max_torque >= 2 * worst  # holds the arm against gravity, with margin
    out = result.path.parent / "cli.toml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["scene", "make", "--urdf", urdf, "-o", str(out), "--seed", "1"]) == 0
    printed = capsys.readouterr().out
    assert f"max_torque {cfg.sim.max_torque:g} Nm" in printed
    assert out.read_text() == result.path.read_text()


def test_the_command_line(tmp_path, capsys):
    out = tmp_path / "s.toml"
    assert main(["scene", "make", "--urdf", "two_link", "-o", str(out), "--seed", "4"]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "IK branch(es)" in printed
    assert "collision-free starts" in printed and "max_torque" not in printed
    assert load_scene(out).config.name == "two_link"
    assert main(["scene", "make", "--urdf", str(tmp_path / "no.urdf"), "-o", str(out)]) == 2
    assert capsys.readouterr().err.startswith("armrl scene make: error:")
    assert main(["scene", "make", "--urdf", "two_link", "-o", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
