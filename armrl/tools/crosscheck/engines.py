"""The arm in PyBullet and MuJoCo, set up so that their dynamics are the URDF's.

See :mod:`armrl.tools.crosscheck` for the settings each engine needs and why.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armrl.model.arm import Arm
from armrl.model.packages import loadable_xml

WIDE_LIMIT = 1000.0  # rad: joint limits of the dynamics copy
BULLET_MAX_SPEED = 1e4  # rad/s: PyBullet's joint-speed clamp (default 100), out of the way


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
    ``<inertial>``, which :class:`Bullet` then fixes, on standard output; its build time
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
            "armrl crosscheck needs PyBullet, a dependency of armrl: pip install pybullet"
        ) from None
    return pybullet


def _bullet_urdf(path: Path, arm: Arm, folder: Path) -> Path:
    """``path``, or, when it names meshes by URI, a copy in ``folder`` whose mesh files are
    all absolute paths (PyBullet resolves no ``package://`` URI)."""
    xml = loadable_xml(ET.parse(path).getroot(), path, arm.package_dirs, absolute=True)
    if xml is None:
        return path
    copy = folder / path.name
    copy.write_text(xml)
    return copy


class Bullet:
    """A PyBullet client holding the arm, set up so that its dynamics are the URDF's.

    ``URDF_USE_IMPLICIT_CYLINDER`` keeps the links' cylinders exact: without it PyBullet
    turns them into convex hulls whose margin adds 1 mm all round.
    """

    def __init__(self, path: Path, arm: Arm, dt: float, gravity, perturb: Perturbation) -> None:
        self.p = p = _pybullet()
        self.client = c = p.connect(p.DIRECT)
        try:
            with _quiet(), tempfile.TemporaryDirectory(prefix="armrl-bullet-") as folder:
                self.body = p.loadURDF(
                    str(_bullet_urdf(path, arm, Path(folder))),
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
        """Disconnect from the physics server."""
        self.p.disconnect(self.client)

    def set_state(self, q, dq=None) -> None:
        """Place the arm at ``q`` with velocities ``dq`` (at rest by default)."""
        dq = np.zeros(len(q)) if dq is None else dq
        for j, a, v in zip(self.movable, q, dq, strict=True):
            self.p.resetJointState(self.body, j, float(a), float(v), physicsClientId=self.client)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q, dq)`` now."""
        s = self.p.getJointStates(self.body, self.movable, physicsClientId=self.client)
        return np.array([x[0] for x in s]), np.array([x[1] for x in s])

    def step(self, tau) -> None:
        """One time step with the joint torques ``tau``."""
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
        """The joint accelerations at ``q``, ``dq`` under ``tau``."""
        p, c = self.p, self.client
        m = np.array(p.calculateMassMatrix(self.body, _floats(q), physicsClientId=c))
        h = np.array(
            p.calculateInverseDynamics(
                self.body, _floats(q), _floats(dq), [0.0] * len(q), physicsClientId=c
            )
        )
        return np.linalg.solve(m, np.asarray(tau, float) - h)


class MuJoCo:
    """The URDF as MuJoCo imports it: no contacts, no limits, semi-implicit Euler."""

    def __init__(self, mujoco, path: Path, arm: Arm, dt: float, gravity) -> None:
        self.mj = mujoco
        self.model = m = mujoco.MjModel.from_xml_path(str(path))
        m.opt.timestep = dt
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        m.opt.gravity[:] = gravity
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        # armrl's model has no joint damping, friction or rotor inertia: a URDF's <dynamics>
        # would give MuJoCo some (PyBullet's are switched off in Bullet)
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
        """Place the arm at ``q`` with velocities ``dq``."""
        self.mj.mj_resetData(self.model, self.data)
        self.data.qpos[self.qpos] = q
        self.data.qvel[self.dof] = dq

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q, dq)`` now."""
        return self.data.qpos[self.qpos].copy(), self.data.qvel[self.dof].copy()

    def step(self, tau) -> None:
        """One time step with the joint torques ``tau``."""
        self.data.qfrc_applied[self.dof] = tau
        self.mj.mj_step(self.model, self.data)

    def acceleration(self, q, dq, tau) -> np.ndarray:
        """The joint accelerations at ``q``, ``dq`` under ``tau``."""
        self.set_state(q, dq)
        self.data.qfrc_applied[self.dof] = tau
        self.mj.mj_forward(self.model, self.data)
        return self.data.qacc[self.dof].copy()


def dynamics_copy(path: Path, folder: Path) -> Path:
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


def load_mujoco():
    """The ``mujoco`` module, or None when it is not installed (it is optional)."""
    try:
        import mujoco
    except ImportError:
        return None
    return mujoco
