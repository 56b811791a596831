"""``armrl crosscheck``: armrl's dynamics and collision checks against PyBullet (and MuJoCo).

What is compared
----------------
1. **Accelerations.**  On every state the armrl trajectories below visit (at the
   start of each control step, with the torque armrl applies there), Pinocchio's
   ABA (:meth:`armrl.model.arm.Arm.forward_dynamics`) against PyBullet's
   ``ddq = M(q)^-1 (tau - h(q, dq))``, with ``M`` from ``p.calculateMassMatrix`` and
   the bias ``h`` from ``p.calculateInverseDynamics`` at zero acceleration.  The
   figure is ``max |ddq_pin - ddq_pb| / max(max |ddq_pb|, 1 rad/s^2)`` over the states.
2. **Trajectories.**  ``K`` random states (angles uniform within the joint limits,
   velocities uniform in +-2 rad/s) are run for ``T`` seconds through
   :class:`armrl.sim.batch.BatchSim` (``B = K`` lanes, default backend) and through
   ``p.stepSimulation`` with ``setTimeStep(dt)``, twice: in torque mode with the
   same random torques (piecewise constant per control period, a few rad/s^2 of
   acceleration, within the effort limits), and in position mode with the same
   random set-point changes, for which the PD law of Eq. 7 is evaluated from
   PyBullet's own state at every substep, ``tau = clip(k1 (q_t + dtheta - q) - k2 dq,
   +-effort)``, exactly as :mod:`armrl.sim.batch` does.  Both integrate semi-implicit
   Euler (velocity first, then position with the new velocity), so the two
   trajectories agree to rounding; the figure is the largest ``|q|`` (rad) and
   ``|dq|`` (rad/s) difference up to a few checkpoints (0.1 s, 0.5 s, 1 s and
   ``T``), judged up to :attr:`Tolerances.horizon` (1 s).  Chaos meter: every lane
   is run in armrl a second time from a start moved by 1e-12 rad, and the report
   gives how much that grows (``nudge_growth``); where it grows a billionfold,
   rounding alone parts any two correct simulators, and a failure says so.
   The dynamics part runs without obstacles, on a copy of the URDF whose joint
   limits are widened to +-1000 rad: the limits are events in armrl (the lane
   stops) and constraints in PyBullet, not dynamics, and would otherwise cut most
   trajectories short.  The copy also drops ``<visual>`` and the joints'
   ``<dynamics>``: armrl's model ignores URDF joint damping and friction, which
   PyBullet and MuJoCo would apply.
   A lane that still ends early (a blow-up past ``sim.max_speed``) is compared
   up to its last valid control step and counted.
3. **Collisions.**  For random configurations within the limits, armrl's coal
   checks (:meth:`~armrl.model.collision.CollisionChecker.any_collision` and
   :meth:`~armrl.model.collision.CollisionChecker.distances`) against PyBullet's
   ``p.getClosestPoints`` between each link of the arm and obstacle bodies made
   with ``p.createCollisionShape(GEOM_CYLINDER | GEOM_BOX)`` and
   ``p.createMultiBody`` at the obstacles' poses, z-extruded to
   :data:`armrl.model.collision.OBSTACLE_HEIGHT` about the arm's plane as
   :meth:`armrl.model.collision.Obstacle.geometry` does.  Configurations whose nearest
   distance is within ``band`` (1 mm) of contact in either checker are skipped;
   the others must agree on contact.  The largest distance difference between
   separated pairs is reported as well: PyBullet rounds box edges and cylinder rims
   with its 1 mm collision margin, so its distances run up to 0.83 mm long (see
   :class:`Tolerances`), which sets the band.  Scenes without obstacles (``--urdf``)
   get a few random circles and boxes in the arm's reach, drawn from the seed.
4. **MuJoCo**, when ``mujoco`` is importable (it is optional): accelerations from
   ``mj_forward``'s ``qacc`` on the same states, and the trajectories through
   ``mj_step`` with ``mjINT_EULER``, which is also semi-implicit Euler (it adds
   ``h * qacc`` to the velocity, then integrates the position with the new
   velocity; it is implicit only in joint damping, which is zeroed here).
   MuJoCo's URDF import is used as is (``mujoco.MjModel.from_xml_path``), with
   gravity set to the scene's, contacts and joint limits disabled
   (``mjDSBL_CONSTRAINT``), damping, friction loss and armature zeroed and the
   time step set to ``dt``.  A URDF MuJoCo cannot import is reported and skipped.

PyBullet settings needed
------------------------
A PyBullet copy has the URDF's dynamics only with all of: ``loadURDF(...,
useFixedBase=True, flags=URDF_USE_INERTIA_FROM_FILE)`` (else it recomputes
inertias from the collision shapes), the scene's gravity (``setGravity``), the
default velocity motors switched off (``setJointMotorControlArray(...,
VELOCITY_CONTROL, forces=0)``), linear, angular and joint damping set to 0 on
every link (PyBullet's defaults are 0.04; joint damping also comes from a URDF's
``<dynamics damping>``), and explicit zero mass and inertia on links without
``<inertial>``, which PyBullet would otherwise give 1 kg.  PyBullet clamps joint
speeds at 100 rad/s: the clamp is lifted with ``changeDynamics(maxJointVelocity=...)``
in a call of its own, because PyBullet 3.2.7 ignores ``jointDamping`` given in the
same call.  Torques are set with ``TORQUE_CONTROL`` before every ``stepSimulation``
(they hold for one step only).  ``calculateMassMatrix``, ``calculateInverseDynamics``
and ``calculateJacobian`` crash on numpy arrays: they get lists of floats.  For the
collision part the links must be loaded with ``URDF_USE_IMPLICIT_CYLINDER``: by
default PyBullet turns cylinders into convex hulls whose margin fattens them by 1 mm.

Exit status
-----------
:func:`run_crosscheck` returns a JSON-ready report whose ``"failures"`` list
names every figure above its :class:`Tolerances` entry; ``armrl crosscheck``
exits 1 when that list is not empty.  :class:`Perturbation` deliberately
breaks the PyBullet copy, so that tests can show the check is not vacuous.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from armrl.model.arm import Arm, load_arm
from armrl.model.collision import OBSTACLE_HEIGHT, CollisionChecker, Obstacle
from armrl.model.scene import Scene, load_scene, scene_from_table
from armrl.sim.batch import BLOWUP, COLLISION, JOINT_LIMIT, BatchSim

WIDE_LIMIT = 1000.0  # rad: joint limits of the dynamics copy
START_SPEED = 2.0  # rad/s: random start velocities are uniform in +-START_SPEED
TORQUE_ACCEL = 4.0  # rad/s^2: random torques are up to this times a joint's effective inertia
POSITION_FRACTION = 0.2  # random set-point changes are up to this times sim.max_position_change
BULLET_MAX_SPEED = 1e4  # rad/s: PyBullet's joint-speed clamp (default 100), out of the way
QUERY_DISTANCE = 10.0  # m: getClosestPoints reports pairs closer than this
NUDGE = 1e-12  # rad: start change whose growth shows how chaotic the trajectories are
CHAOS_ROUNDING = 1e-15  # rounding-level start difference assumed by the chaos hint
CHECKPOINTS = (0.1, 0.5)  # s, besides the tolerance's horizon and the whole duration


@dataclass(frozen=True)
class Tolerances:
    """The largest figures :func:`run_crosscheck` accepts.

    Attributes
    ----------
    acceleration
        Relative joint-acceleration error, ABA against PyBullet and MuJoCo
        (measured: at most 1e-13 on 2..5-link arms).
    trajectory
        Largest ``|q|`` (rad) and ``|dq|`` (rad/s) difference up to ``horizon``
        (measured over 1 s: 1e-14 on the packaged scene, at most 6e-11 on generated
        2..5-link arms at dt = 2 ms).
    horizon
        Seconds over which ``trajectory`` applies; later divergence is reported only.
        On chaotic trajectories rounding differences grow exponentially: light arms
        under the PD law at dt = 5 ms part by up to 0.5 within 1 s while their
        accelerations agree to 1e-14; the report then says so (``nudge_growth``).
    collisions
        Contact disagreements outside the band.
    distance
        Largest distance difference (m) between separated link-obstacle pairs.
        PyBullet rounds box edges and cylinder rims with its 1 mm collision margin, so
        its distances exceed the exact ones by up to ``2 (sqrt(2) - 1) mm = 8.28e-4 m``
        (measured: 8.28e-4 m, never below -2e-6 m).
    """

    acceleration: float = 1e-9
    trajectory: float = 1e-8
    horizon: float = 1.0
    collisions: int = 0
    distance: float = 1e-3


@dataclass(frozen=True)
class Perturbation:
    """A deliberate fault in the PyBullet copy (a test hook: the check must then fail).

    Attributes
    ----------
    mass_scale
        Factor on the mass of every moving PyBullet link.
    obstacle_shift
        Shift (m) of every PyBullet obstacle along x.
    """

    mass_scale: float = 1.0
    obstacle_shift: float = 0.0


# -- the arm in the other simulators --------------------------------------------------------------
def _floats(x) -> list[float]:
    """PyBullet's dynamics calls crash on numpy arrays: plain lists of floats only."""
    return [float(v) for v in x]


def _massless_links(path: Path) -> set[str]:
    return {
        link.get("name")
        for link in ET.parse(path).getroot().findall("link")
        if link.find("inertial") is None
    }


@contextlib.contextmanager
def _quiet(fds: tuple[int, ...] = (1,)):
    """Keep what PyBullet prints with C's ``printf`` (warnings about links without
    ``<inertial>``, which :class:`_Bullet` then fixes, on standard output; its build time
    on standard error) out of the report: file descriptors ``fds`` go to ``/dev/null``."""
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(fd) for fd in fds]
    except OSError:  # no such file descriptor: nothing to protect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).fflush(None)
        for fd, copy in zip(fds, saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def _pybullet():
    try:
        with _quiet((1, 2)):
            import pybullet
    except ImportError:
        raise ImportError(
            "armrl crosscheck needs PyBullet: pip install pybullet (or armrl[test])"
        ) from None
    return pybullet


class _Bullet:
    """A PyBullet client holding the arm, set up so that its dynamics are the URDF's.

    ``URDF_USE_IMPLICIT_CYLINDER`` keeps the links' cylinders exact: without it PyBullet
    turns them into convex hulls whose margin adds 1 mm all round.
    """

    def __init__(self, path: Path, arm: Arm, dt: float, gravity, perturb: Perturbation) -> None:
        self.p = p = _pybullet()
        self.client = c = p.connect(p.DIRECT)
        try:
            with _quiet():
                self.body = p.loadURDF(
                    str(path),
                    useFixedBase=True,
                    flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER,
                    physicsClientId=c,
                )
            p.setGravity(*_floats(gravity), physicsClientId=c)
            p.setTimeStep(dt, physicsClientId=c)
            count = p.getNumJoints(self.body, physicsClientId=c)
            infos = [p.getJointInfo(self.body, j, physicsClientId=c) for j in range(count)]
            self.movable = [j for j, info in enumerate(infos) if info[2] != p.JOINT_FIXED]
            names = [infos[j][1].decode() for j in self.movable]
            if names != arm.joint_names:
                raise RuntimeError(
                    f"{path}: PyBullet's joints {names} are not armrl's {arm.joint_names}"
                )
            self.link_index = {info[12].decode(): j for j, info in enumerate(infos)}
            massless = _massless_links(path)
            for link in range(-1, count):
                p.changeDynamics(
                    self.body,
                    link,
                    linearDamping=0.0,
                    angularDamping=0.0,
                    jointDamping=0.0,
                    physicsClientId=c,
                )
                # a call of its own: given together with jointDamping, maxJointVelocity makes
                # PyBullet 3.2.7 ignore the jointDamping (the URDF's damping stays in force)
                p.changeDynamics(
                    self.body, link, maxJointVelocity=BULLET_MAX_SPEED, physicsClientId=c
                )
                name = (
                    p.getBodyInfo(self.body, physicsClientId=c)[0] if link < 0 else infos[link][12]
                ).decode()
                if name in massless:  # PyBullet would give it 1 kg
                    p.changeDynamics(
                        self.body,
                        link,
                        mass=0.0,
                        localInertiaDiagonal=[0.0, 0.0, 0.0],
                        physicsClientId=c,
                    )
                elif link >= 0 and perturb.mass_scale != 1.0:
                    mass = p.getDynamicsInfo(self.body, link, physicsClientId=c)[0]
                    p.changeDynamics(
                        self.body, link, mass=mass * perturb.mass_scale, physicsClientId=c
                    )
            p.setJointMotorControlArray(
                self.body,
                self.movable,
                p.VELOCITY_CONTROL,
                forces=[0.0] * len(self.movable),
                physicsClientId=c,
            )
        except BaseException:
            p.disconnect(c)
            raise

    def close(self) -> None:
        self.p.disconnect(self.client)

    def set_state(self, q, dq=None) -> None:
        dq = np.zeros(len(q)) if dq is None else dq
        for j, a, v in zip(self.movable, q, dq, strict=True):
            self.p.resetJointState(self.body, j, float(a), float(v), physicsClientId=self.client)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.p.getJointStates(self.body, self.movable, physicsClientId=self.client)
        return np.array([x[0] for x in s]), np.array([x[1] for x in s])

    def step(self, tau) -> None:
        p = self.p
        p.setJointMotorControlArray(
            self.body,
            self.movable,
            p.TORQUE_CONTROL,
            forces=_floats(tau),
            physicsClientId=self.client,
        )
        p.stepSimulation(physicsClientId=self.client)

    def acceleration(self, q, dq, tau) -> np.ndarray:
        p, c = self.p, self.client
        m = np.array(p.calculateMassMatrix(self.body, _floats(q), physicsClientId=c))
        h = np.array(
            p.calculateInverseDynamics(
                self.body, _floats(q), _floats(dq), [0.0] * len(q), physicsClientId=c
            )
        )
        return np.linalg.solve(m, np.asarray(tau, float) - h)


class _MuJoCo:
    """The URDF as MuJoCo imports it: no contacts, no limits, semi-implicit Euler."""

    def __init__(self, mujoco, path: Path, arm: Arm, dt: float, gravity) -> None:
        self.mj = mujoco
        self.model = m = mujoco.MjModel.from_xml_path(str(path))
        m.opt.timestep = dt
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        m.opt.gravity[:] = gravity
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        # armrl's model has no joint damping, friction or rotor inertia: a URDF's <dynamics>
        # would give MuJoCo some (PyBullet's are switched off in _Bullet)
        m.dof_damping[:] = 0.0
        m.dof_frictionloss[:] = 0.0
        m.dof_armature[:] = 0.0
        self.data = mujoco.MjData(m)
        try:
            joints = [m.joint(name) for name in arm.joint_names]
        except KeyError as exc:
            raise RuntimeError(f"{path}: MuJoCo lacks joint {exc}") from None
        self.qpos = np.array([int(j.qposadr[0]) for j in joints])
        self.dof = np.array([int(j.dofadr[0]) for j in joints])
        if m.nv != arm.n_joints:
            raise RuntimeError(
                f"{path}: MuJoCo has {m.nv} degrees of freedom, armrl {arm.n_joints}"
            )

    def set_state(self, q, dq) -> None:
        self.mj.mj_resetData(self.model, self.data)
        self.data.qpos[self.qpos] = q
        self.data.qvel[self.dof] = dq

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos[self.qpos].copy(), self.data.qvel[self.dof].copy()

    def step(self, tau) -> None:
        self.data.qfrc_applied[self.dof] = tau
        self.mj.mj_step(self.model, self.data)

    def acceleration(self, q, dq, tau) -> np.ndarray:
        self.set_state(q, dq)
        self.data.qfrc_applied[self.dof] = tau
        self.mj.mj_forward(self.model, self.data)
        return self.data.qacc[self.dof].copy()


def _dynamics_copy(path: Path, folder: Path) -> Path:
    """The URDF with joint limits widened to +-WIDE_LIMIT, without ``<visual>`` and without
    the joints' ``<dynamics>`` (damping and friction, which armrl's model does not have)."""
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    for joint in root.findall("joint"):
        for dynamics in joint.findall("dynamics"):
            joint.remove(dynamics)
        limit = joint.find("limit")
        if joint.get("type") == "revolute" and limit is not None:
            limit.set("lower", repr(-WIDE_LIMIT))
            limit.set("upper", repr(WIDE_LIMIT))
    out = folder / path.name
    ET.ElementTree(root).write(out, encoding="unicode", xml_declaration=True)
    return out


def _mujoco():
    try:
        import mujoco
    except ImportError:
        return None
    return mujoco


# -- inputs ---------------------------------------------------------------------------------------
def scene_for_urdf(urdf: str | os.PathLike) -> Scene:
    """A scene of the URDF alone: no obstacles, default timing and gains, a reachable goal."""
    urdf = Path(urdf)
    arm = load_arm(urdf)
    inner, outer = arm.reach()
    goal = arm.base_xy + np.array([(inner + outer) / 2, 0.0])
    table = {
        "name": urdf.stem,
        "urdf": urdf.name,
        "goal": {"position": goal.tolist(), "tolerance": 0.01},
    }
    return scene_from_table(table, base=urdf.parent)


def random_obstacles(arm: Arm, rng: np.random.Generator, count: int = 3) -> tuple[Obstacle, ...]:
    """``count`` circles and boxes within the arm's reach, clear of its base."""
    inner, outer = arm.reach()
    base = arm.base_xy
    out: list[Obstacle] = []
    while len(out) < count:
        r = rng.uniform(max(inner, 0.3 * outer), 0.9 * outer)
        phi = rng.uniform(-math.pi, math.pi)
        center = base + r * np.array([math.cos(phi), math.sin(phi)])
        size = rng.uniform(0.05, 0.15) * outer
        if len(out) % 2 == 0:
            o = Obstacle(f"circle{len(out)}", "circle", tuple(center.tolist()), radius=size)
        else:
            o = Obstacle(
                f"box{len(out)}",
                "box",
                tuple(center.tolist()),
                size=(2 * size, float(rng.uniform(0.5, 2.0)) * size),
                angle=float(rng.uniform(-math.pi, math.pi)),
            )
        if not o.contains(base, margin=0.1 * outer):
            out.append(o)
    return tuple(out)


def _sample_q(arm: Arm, rng: np.random.Generator, count: int) -> np.ndarray:
    lo, hi = np.maximum(arm.lower, -math.pi), np.minimum(arm.upper, math.pi)
    return rng.uniform(lo, hi, (count, arm.n_joints))


# -- the three parts ------------------------------------------------------------------------------
def _armrl_run(scene: Scene, mode: str, q0, dq0, actions):
    """States ``(S + 1, 2, K, n)`` of BatchSim and the last valid control step of each lane."""
    steps, k, _ = actions.shape
    sim = BatchSim(scene, batch=k, mode=mode)
    sim.set_state(np.arange(k), q0, dq0)
    states = np.empty((steps + 1, 2) + sim.q.shape)
    states[0] = sim.q, sim.dq
    last = np.full(k, steps)
    for s in range(steps):
        event = sim.step(actions[s]).event
        ended = np.isin(event, (COLLISION, JOINT_LIMIT, BLOWUP)) & (last == steps)
        last[ended] = s
        states[s + 1] = sim.q, sim.dq
    return states, last


def _other_run(engine, scene: Scene, mode: str, q0, dq0, actions, effort) -> np.ndarray:
    """The same runs through PyBullet or MuJoCo, lane after lane: ``(S + 1, 2, K, n)``."""
    cfg = scene.config
    steps, lanes, _ = actions.shape
    out = np.empty((steps + 1, 2) + q0.shape)
    for lane in range(lanes):
        engine.set_state(q0[lane], dq0[lane])
        out[0, :, lane] = engine.state()
        for s in range(steps):
            action = actions[s, lane]
            if mode == "position":
                target = engine.state()[0] + action
            for _ in range(cfg.sim.substeps):
                if mode == "position":
                    q, dq = engine.state()
                    tau = np.clip(cfg.pd.k1 * (target - q) - cfg.pd.k2 * dq, -effort, effort)
                else:
                    tau = action
                engine.step(tau)
            out[s + 1, :, lane] = engine.state()
    return out


def _divergence(ours, theirs, last, checkpoints) -> list[dict]:
    """Largest ``|q|`` and ``|dq|`` differences up to each checkpoint control step."""
    steps = ours.shape[0] - 1
    valid = np.arange(steps + 1)[:, None] <= last[None, :]  # (S + 1, K)
    diff = np.where(valid[:, None, :, None], np.abs(ours - theirs), 0.0).max(axis=3)  # (S+1, 2, K)
    rows = []
    for t, index in checkpoints:
        upto = diff[: index + 1].max(axis=(0, 2))
        rows.append({"t": t, "q": float(upto[0]), "dq": float(upto[1])})
    return rows


def _applied_torques(scene: Scene, mode: str, states, actions, last, effort):
    """The states each lane visits and the torque armrl applies there (first substep)."""
    qs, dqs, taus = [], [], []
    cfg = scene.config
    for s in range(actions.shape[0]):
        lanes = last >= s
        q, dq = states[s, 0, lanes], states[s, 1, lanes]
        if mode == "position":
            tau = np.clip(cfg.pd.k1 * actions[s, lanes] - cfg.pd.k2 * dq, -effort, effort)
        else:
            tau = actions[s, lanes]
        qs.append(q)
        dqs.append(dq)
        taus.append(tau)
    return np.concatenate(qs), np.concatenate(dqs), np.concatenate(taus)


def _relative_error(ours: np.ndarray, theirs: np.ndarray) -> float:
    scale = np.maximum(np.abs(theirs).max(axis=1), 1.0)
    return float((np.abs(ours - theirs).max(axis=1) / scale).max()) if len(ours) else 0.0


def _dynamics(
    scene: Scene, trajectories: int, seconds: float, horizon: float, rng, perturb, mujoco
) -> dict:
    cfg = scene.config
    period = scene.control_period
    steps = max(1, round(seconds / period))
    times = (*CHECKPOINTS, horizon, seconds)
    checkpoints = sorted({min(max(1, round(t / period)), steps) for t in times})
    checkpoints = [(round(i * period, 12), i) for i in checkpoints]
    judged = min(max(1, round(horizon / period)), steps)  # the step the tolerance applies to
    report: dict = {
        "control_steps": steps,
        "control_period": period,
        "judged_up_to": round(judged * period, 12),
    }
    with tempfile.TemporaryDirectory(prefix="armrl-crosscheck-") as folder:
        path = _dynamics_copy(scene.arm.path, Path(folder))
        free_cfg = dataclasses.replace(
            cfg, obstacles=(), sim=dataclasses.replace(cfg.sim, max_steps=10**12)
        )
        free = Scene(free_cfg, path=scene.path, urdf=path)
        arm, n, effort = free.arm, free.arm.n_joints, free.arm.effort
        q0 = _sample_q(scene.arm, rng, trajectories)
        dq0 = rng.uniform(-START_SPEED, START_SPEED, (trajectories, n))
        # effective inertia of each joint with the others free: 1 / diag(M^-1) at q = 0
        mass = pin.crba(arm.model, arm.data, np.zeros(n))
        mass = np.triu(mass) + np.triu(mass, 1).T
        torque_max = np.minimum(effort, TORQUE_ACCEL / np.diag(np.linalg.inv(mass)))
        torques = rng.uniform(-torque_max, torque_max, (steps, trajectories, n))
        change = POSITION_FRACTION * cfg.sim.max_position_change
        changes = rng.uniform(-change, change, (steps, trajectories, n))
        bullet = _Bullet(path, arm, cfg.sim.dt, cfg.sim.gravity, perturb)
        engine_mj = None
        if mujoco is not None:
            try:
                engine_mj = _MuJoCo(mujoco, path, arm, cfg.sim.dt, cfg.sim.gravity)
            except Exception as exc:  # MuJoCo's URDF import is optional: report, do not fail
                report["mujoco_error"] = f"{type(exc).__name__}: {exc}"
        try:
            visited = [[], [], []]
            for mode, actions in (("torque", torques), ("position", changes)):
                # the lanes twice: as given, and from starts moved by NUDGE (chaos meter)
                both, last = _armrl_run(
                    free,
                    mode,
                    np.concatenate([q0, q0 + NUDGE]),
                    np.concatenate([dq0, dq0]),
                    np.concatenate([actions, actions], axis=1),
                )
                ours, nudged = both[:, :, :trajectories], both[:, :, trajectories:]
                last, last_nudged = last[:trajectories], last[trajectories:]
                theirs = _other_run(bullet, free, mode, q0, dq0, actions, effort)
                growth = _divergence(ours, nudged, np.minimum(last, last_nudged), checkpoints)
                entry = {
                    "ended_early": int((last < steps).sum()),
                    "nudge_growth": [
                        {"t": r["t"], "q": r["q"] / NUDGE, "dq": r["dq"] / NUDGE} for r in growth
                    ],
                    "max_speed": float(np.abs(ours[:, 1]).max()),
                    "max_angle_change": float(np.abs(ours[:, 0] - ours[0, 0]).max()),
                    "pybullet": _divergence(ours, theirs, last, checkpoints),
                }
                if engine_mj is not None:
                    theirs = _other_run(engine_mj, free, mode, q0, dq0, actions, effort)
                    entry["mujoco"] = _divergence(ours, theirs, last, checkpoints)
                report[mode] = entry
                for store, x in zip(
                    visited, _applied_torques(free, mode, ours, actions, last, effort), strict=True
                ):
                    store.append(x)
            q, dq, tau = (np.concatenate(x) for x in visited)
            ddq = arm.forward_dynamics(q, dq, tau)
            report["states"] = len(q)
            report["max_acceleration"] = float(np.abs(ddq).max())
            pb = np.array([bullet.acceleration(*x) for x in zip(q, dq, tau, strict=True)])
            report["acceleration_pybullet"] = _relative_error(ddq, pb)
            if engine_mj is not None:
                mj = np.array([engine_mj.acceleration(*x) for x in zip(q, dq, tau, strict=True)])
                report["acceleration_mujoco"] = _relative_error(ddq, mj)
        finally:
            bullet.close()
    return report


def _bullet_obstacle(p, client, o: Obstacle, z: float, shift: float) -> int:
    if o.kind == "circle":
        shape = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=o.radius, height=OBSTACLE_HEIGHT, physicsClientId=client
        )
    else:
        half = [o.size[0] / 2, o.size[1] / 2, OBSTACLE_HEIGHT / 2]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    return p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=shape,
        basePosition=[o.center[0] + shift, o.center[1], z],
        baseOrientation=p.getQuaternionFromEuler([0.0, 0.0, o.angle]),
        physicsClientId=client,
    )


def _collisions(scene: Scene, configurations: int, band: float, rng, perturb) -> dict:
    arm = scene.arm
    obstacles, generated = scene.obstacles, False
    if not obstacles:
        obstacles, generated = random_obstacles(arm, rng), True
    checker = CollisionChecker(arm, obstacles)
    gm = checker.geometry_model
    frames = arm.model.frames
    # the checker's pairs: every link geometry (in model order) times every obstacle
    links = [frames[g.parentFrame].name for g in gm.geometryObjects if g.parentJoint != 0]
    pair_keys = [(link, oi) for link in links for oi in range(len(obstacles))]
    assert len(pair_keys) == len(checker.pairs)
    keys = sorted(set(pair_keys))  # PyBullet's link = the union of its collision shapes
    group = np.array([keys.index(key) for key in pair_keys])
    q = _sample_q(arm, rng, configurations)
    hit = checker.any_collision(np.ascontiguousarray(q))
    ours = np.full((configurations, len(keys)), np.inf)
    for k in range(configurations):
        np.minimum.at(ours[k], group, checker.distances(q[k]))
    bullet = _Bullet(arm.path, arm, 0.01, (0.0, 0.0, 0.0), Perturbation())
    p, c = bullet.p, bullet.client
    try:
        bodies = [_bullet_obstacle(p, c, o, arm.plane_z, perturb.obstacle_shift) for o in obstacles]
        theirs = np.full_like(ours, QUERY_DISTANCE)
        for k in range(configurations):
            bullet.set_state(q[k])
            for i, (link, oi) in enumerate(keys):
                points = p.getClosestPoints(
                    bullet.body,
                    bodies[oi],
                    QUERY_DISTANCE,
                    linkIndexA=bullet.link_index[link],
                    physicsClientId=c,
                )
                if points:
                    theirs[k, i] = min(pt[8] for pt in points)
    finally:
        bullet.close()
    near_ours, near_theirs = ours.min(axis=1), theirs.min(axis=1)
    skip = (np.abs(near_ours) < band) | (np.abs(near_theirs) < band)
    disagree = ~skip & (hit != (near_theirs <= 0.0))
    separated = (ours > 0) & (theirs > 0)
    penetrating = (ours < 0) & (theirs < 0)
    return {
        "obstacles": [dataclasses.asdict(o) for o in obstacles],
        "generated_obstacles": generated,
        "configurations": configurations,
        "pairs": len(keys),
        "in_contact": int(hit.sum()),
        "skipped": int(skip.sum()),
        "band": band,
        "disagreements": int(disagree.sum()),
        "fcl_any_vs_distances": int((~skip & (hit != (near_ours <= 0.0))).sum()),
        "max_distance_error": float(np.abs(ours - theirs)[separated].max(initial=0.0)),
        "max_depth_error": float(np.abs(ours - theirs)[penetrating].max(initial=0.0)),
        # PyBullet's rounded edges can only push its surfaces away: expect [~0, 8.3e-4] m
        "signed_error_range": [
            float((theirs - ours)[separated | penetrating].min(initial=0.0)),
            float((theirs - ours)[separated | penetrating].max(initial=0.0)),
        ],
    }


# -- the whole check ------------------------------------------------------------------------------
def run_crosscheck(
    scene: Scene | str | os.PathLike | None = None,
    urdf: str | os.PathLike | None = None,
    trajectories: int = 8,
    seconds: float = 1.0,
    seed: int = 0,
    configurations: int = 300,
    band: float = 1e-3,
    tolerances: Tolerances | None = None,
    perturb: Perturbation | None = None,
    use_mujoco: bool = True,
) -> dict:
    """Cross-check armrl against PyBullet (and MuJoCo); see the module docstring.

    Parameters
    ----------
    scene
        A :class:`~armrl.model.scene.Scene` or a scene file.  Without it, the scene of
        ``urdf`` alone (:func:`scene_for_urdf`), or the packaged default scene.
    urdf
        With ``scene``: use this URDF instead of the scene's.
    trajectories
        Random start states ``K`` (lanes of the batch).
    seconds
        Duration ``T`` of each trajectory.
    seed
        Seed of every random draw.
    configurations
        Random configurations of the collision part.
    band
        Skip configurations within this distance (m) of contact in either checker.
    tolerances
        Limits of the figures (default :class:`Tolerances`).
    perturb
        A deliberate fault in the PyBullet copy (test hook).
    use_mujoco
        Also compare with MuJoCo when it is importable.

    Returns
    -------
    dict
        JSON-ready figures; ``"failures"`` lists every figure above its tolerance.
    """
    tolerances = tolerances or Tolerances()
    perturb = perturb or Perturbation()
    if trajectories < 1 or configurations < 1 or not seconds > 0:
        raise ValueError("trajectories, configurations and seconds must be positive")
    if isinstance(scene, Scene):
        if urdf is not None:
            raise ValueError("give a Scene object or a URDF override, not both")
    elif scene is None and urdf is not None:
        scene = scene_for_urdf(urdf)
    else:
        scene = load_scene(scene, urdf=urdf)
    mujoco = _mujoco() if use_mujoco else None
    rng = np.random.default_rng(seed)
    report: dict = {
        "urdf": str(scene.arm.path.resolve()),
        "scene": str(Path(scene.path).resolve()) if scene.path else None,
        "joints": scene.arm.n_joints,
        "trajectories": trajectories,
        "seconds": seconds,
        "seed": seed,
        "dt": scene.config.sim.dt,
        "substeps": scene.config.sim.substeps,
        "mujoco": getattr(mujoco, "__version__", None),
        "perturbation": dataclasses.asdict(perturb),
        "tolerances": dataclasses.asdict(tolerances),
    }
    report["dynamics"] = _dynamics(
        scene, trajectories, seconds, tolerances.horizon, rng, perturb, mujoco
    )
    report["collision"] = _collisions(scene, configurations, band, rng, perturb)
    report["failures"] = failures(report, tolerances)
    return report


def _judged_row(rows: list[dict], t: float) -> dict:
    return next(r for r in rows if abs(r["t"] - t) < 1e-9)


def failures(report: dict, tolerances: Tolerances) -> list[str]:
    """Every figure of ``report`` above its tolerance, as readable sentences."""
    out = []
    dyn, col = report["dynamics"], report["collision"]
    for engine in ("pybullet", "mujoco"):
        value = dyn.get(f"acceleration_{engine}")
        if value is not None and not value <= tolerances.acceleration:
            out.append(
                f"acceleration error vs {engine} {value:.3g} > tolerance "
                f"{tolerances.acceleration:g}"
            )
        for mode in ("torque", "position"):
            rows = dyn[mode].get(engine)
            if rows is None:
                continue
            row = _judged_row(rows, dyn["judged_up_to"])
            worst = max(row["q"], row["dq"])
            if not worst <= tolerances.trajectory:
                nudge = _judged_row(dyn[mode]["nudge_growth"], row["t"])
                growth = max(nudge["q"], nudge["dq"])
                hint = ""
                if growth * CHAOS_ROUNDING > tolerances.trajectory:
                    hint = (
                        f" (chaotic: in armrl itself a start change of {NUDGE:g} rad grows "
                        f"{growth:.2g}-fold by then, so rounding alone can explain it; check "
                        "the accelerations, or shorten --horizon)"
                    )
                out.append(
                    f"{mode} trajectory divergence vs {engine} {worst:.3g} up to {row['t']:g} s "
                    f"> tolerance {tolerances.trajectory:g}{hint}"
                )
    for mode in ("torque", "position"):
        if dyn[mode]["ended_early"] == report["trajectories"]:
            out.append(f"{mode}: every trajectory ended early (blow-up): nothing compared")
    if col["disagreements"] > tolerances.collisions:
        out.append(
            f"{col['disagreements']} collision disagreements > tolerance {tolerances.collisions}"
        )
    if not col["max_distance_error"] <= tolerances.distance:
        out.append(
            f"distance error {col['max_distance_error']:.3g} m > tolerance {tolerances.distance:g}"
        )
    return out


def format_report(report: dict) -> str:
    """The report as a readable table (the figures of ``--json``, rounded)."""
    dyn, col, tol = report["dynamics"], report["collision"], report["tolerances"]
    if report["mujoco"] is None:
        mujoco = "not installed (pip install mujoco): skipped"
    elif "mujoco_error" in dyn:
        mujoco = f"{report['mujoco']}, cannot load the URDF ({dyn['mujoco_error']}): skipped"
    else:
        mujoco = report["mujoco"]
    lines = [
        f"armrl crosscheck: {report['urdf']}"
        + (f" (scene {report['scene']})" if report["scene"] else ""),
        f"  {report['joints']} joints; {report['trajectories']} trajectories x "
        f"{report['seconds']:g} s; dt {report['dt']:g} s x {report['substeps']} substeps; "
        f"seed {report['seed']}; MuJoCo {mujoco}",
        "",
    ]

    def mark(value, limit) -> str:
        return "" if value <= limit else "  FAIL"

    engines = ["pybullet"] + (["mujoco"] if "acceleration_mujoco" in dyn else [])
    lines.append(f"{'joint accelerations, relative error':<44}{'value':>10}{'tolerance':>11}")
    states = dyn["states"]
    for engine in engines:
        value = dyn[f"acceleration_{engine}"]
        lines.append(
            f"  {f'ABA vs {engine} ({states} states)':<42}{value:10.2e}"
            f"{tol['acceleration']:11.0e}{mark(value, tol['acceleration'])}"
        )
    lines.append("")
    times = [r["t"] for r in dyn["torque"]["pybullet"]]
    head = "".join(f"{f'q<={t:g}s':>10}{f'dq<={t:g}s':>10}" for t in times)
    lines.append(f"{'max divergence':<24}{head}{'tolerance':>11}")
    for mode in ("torque", "position"):
        entry = dyn[mode]
        for engine in engines:
            cells = "".join(f"{r['q']:10.2e}{r['dq']:10.2e}" for r in entry[engine])
            row = _judged_row(entry[engine], dyn["judged_up_to"])
            lines.append(
                f"  {mode + ' vs ' + engine:<22}{cells}{tol['trajectory']:11.0e}"
                f"{mark(max(row['q'], row['dq']), tol['trajectory'])}"
            )
        nudge = _judged_row(entry["nudge_growth"], dyn["judged_up_to"])
        lines.append(
            f"    ({mode}: speeds up to {entry['max_speed']:.1f} rad/s, angles moved up to "
            f"{entry['max_angle_change']:.2f} rad, {entry['ended_early']} lane(s) ended early; "
            f"a {NUDGE:g} rad start change grows {max(nudge['q'], nudge['dq']):.2g}-fold "
            f"by {nudge['t']:g} s)"
        )
    lines.append(f"    (tolerance applies up to {dyn['judged_up_to']:g} s)")
    lines.append("")
    low, high = col["signed_error_range"]
    lines += [
        f"{'collisions vs pybullet':<44}{'value':>10}{'tolerance':>11}",
        f"  {'contact disagreements outside the band':<42}{col['disagreements']:10d}"
        f"{tol['collisions']:11d}{mark(col['disagreements'], tol['collisions'])}",
        f"  {'max distance error, separated pairs (m)':<42}{col['max_distance_error']:10.2e}"
        f"{tol['distance']:11.0e}{mark(col['max_distance_error'], tol['distance'])}",
        f"  {'max depth error, penetrating pairs (m)':<42}{col['max_depth_error']:10.2e}",
        f"    ({col['configurations']} configurations, {col['in_contact']} in contact, "
        f"{col['skipped']} within {col['band']:g} m of contact, skipped;",
        f"     {col['pairs']} link-obstacle pairs, {len(col['obstacles'])} "
        f"{'generated ' if col['generated_obstacles'] else ''}obstacles;",
        f"     PyBullet - armrl distance in [{low:.2e}, {high:.2e}] m; FCL any_collision and "
        f"distances disagree {col['fcl_any_vs_distances']}x)",
        "",
    ]
    if report["failures"]:
        lines += ["FAILED:"] + [f"  {f}" for f in report["failures"]]
    else:
        lines.append("ok: every figure within its tolerance")
    return "\n".join(lines)
