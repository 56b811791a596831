"""Cross-checks of armrl's dynamics against PyBullet and against conservation laws.

What is cross-checked
---------------------
* :meth:`armrl.Arm.forward_dynamics` (Pinocchio's ABA) against PyBullet's
  ``ddq = M(q)^-1 (tau - h(q, dq))``, with ``M`` from ``p.calculateMassMatrix`` and the
  bias forces ``h`` from ``p.calculateInverseDynamics`` at zero acceleration, for random
  states and torques on every URDF in ``urdf/`` and on 2..4-link arms generated here
  (random lengths, masses, centres of mass off the link axis, origins turned about z,
  flipped axes, products of inertia, rotated inertial frames, massless flanges, a tip
  with mass): relative error below 1e-9 (measured: at most 5e-14).  ``M`` is also held against
  ``pin.crba`` and ``h`` against ``pin.rnea``.
* A trajectory of :class:`armrl.sim.batch.BatchSim` (torque mode, constant torque, 0.5 s)
  against ``p.stepSimulation`` with ``TORQUE_CONTROL`` from the same state: PyBullet
  integrates with the same semi-implicit Euler step (velocity first, then position
  with the new velocity), and the two agree to rounding (measured: at most 3e-15 in q and dq).
  Explicit Euler, for contrast, is 6e-4 to 2e-3 away.
* Energy: with zero torque the kinetic energy of the simulated arm stays within a
  small relative drift (measured 0.23 % over 2 s at dt = 1 ms on a 3-link arm), the
  drift halves with dt (a first-order scheme), and with a constant torque the
  work-energy balance ``T(t) - T(0) = tau . (q(t) - q(0))`` holds to the same order
  (measured 0.28 % of the largest energy).
  Note: with a configuration-dependent mass matrix semi-implicit Euler in velocity
  coordinates is not symplectic, so the drift grows secularly (measured 17 % over 60 s
  at dt = 2 ms on the 3-link arm), it is not a bounded oscillation.
"""

from __future__ import annotations

import contextlib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from armrl import Arm, load_arm
from armrl.model.arm import GRAVITY
from armrl.model.scene import scene_from_table
from armrl.sim import NONE, BatchSim

from chains import chain_urdf

p = pytest.importorskip("pybullet")

URDF_DIR = Path(__file__).resolve().parents[1] / "urdf"
ACCEL_RTOL = 1e-9


def random_chain(n: int, seed: int, **overrides) -> str:
    """A chain of ``n`` links with random lengths, masses and every oddity switched on."""
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.15, 0.6, n)
    kwargs = dict(
        com=[(float(x), *rng.uniform(-0.03, 0.03, 2).tolist()) for x in lengths * 0.45],
        yaw=rng.uniform(-0.8, 0.8, n).tolist(),
        z=rng.uniform(-0.05, 0.05, n).tolist(),
        axes=[str(a) for a in rng.choice(["0 0 1", "0 0 -1"], n)],
        products=[(ixy, 0.0, 0.0) for ixy in (rng.uniform(-1, 1, n) * 1e-4).tolist()],
        inertial_rpy=[tuple(rng.uniform(-0.5, 0.5, 3).tolist()) for _ in range(n)],
        flange=bool(seed % 2),
        tip_mass=float(rng.uniform(0.0, 0.3)) if seed % 3 else 0.0,
    )
    kwargs.update(overrides)
    return chain_urdf(lengths.tolist(), rng.uniform(0.1, 2.0, n).tolist(), **kwargs)


# -- PyBullet, set up so that its dynamics are those of the URDF -----------------------------------
def _floats(x) -> list[float]:
    """PyBullet's dynamics calls crash on numpy arrays: plain lists of floats only."""
    return [float(v) for v in x]


@contextlib.contextmanager
def bullet(path: Path, dt: float | None = None):
    """``(client, body, movable joint indices)`` of a fixed-base PyBullet copy of the URDF."""
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(
            str(path),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
        p.setGravity(*GRAVITY, physicsClientId=client)  # the world's, as load_arm's default
        if dt is not None:
            p.setTimeStep(dt, physicsClientId=client)
        count = p.getNumJoints(body, physicsClientId=client)
        infos = [p.getJointInfo(body, j, physicsClientId=client) for j in range(count)]
        movable = [j for j, info in enumerate(infos) if info[2] != p.JOINT_FIXED]
        massless = {
            link.get("name")
            for link in ET.parse(path).getroot().findall("link")
            if link.find("inertial") is None
        }
        for link in range(-1, count):
            p.changeDynamics(
                body,
                link,
                linearDamping=0,
                angularDamping=0,
                jointDamping=0,
                physicsClientId=client,
            )
            name = (
                p.getBodyInfo(body, physicsClientId=client)[0] if link < 0 else infos[link][12]
            ).decode()
            if name in massless:  # PyBullet would give it 1 kg
                p.changeDynamics(
                    body,
                    link,
                    mass=0.0,
                    localInertiaDiagonal=[0.0, 0.0, 0.0],
                    physicsClientId=client,
                )
        p.setJointMotorControlArray(
            body, movable, p.VELOCITY_CONTROL, forces=[0.0] * len(movable), physicsClientId=client
        )
        yield client, body, movable
    finally:
        p.disconnect(client)


def bullet_mass_bias(client, body, q, dq) -> tuple[np.ndarray, np.ndarray]:
    m = np.array(p.calculateMassMatrix(body, _floats(q), physicsClientId=client))
    h = np.array(
        p.calculateInverseDynamics(
            body, _floats(q), _floats(dq), [0.0] * len(q), physicsClientId=client
        )
    )
    return m, h


def _generated(tmp_path_factory, text: str, name: str) -> Path:
    path = tmp_path_factory.mktemp("arms") / name
    path.write_text(text)
    return path


URDFS = sorted(URDF_DIR.glob("*.urdf"))
GENERATED = {f"chain{n}-seed{seed}": (n, seed) for n in (2, 3, 4) for seed in range(3)}


@pytest.fixture(params=[u.name for u in URDFS] + sorted(GENERATED))
def urdf(request, tmp_path_factory) -> Path:
    if request.param in GENERATED:
        n, seed = GENERATED[request.param]
        return _generated(tmp_path_factory, random_chain(n, seed), f"{request.param}.urdf")
    return URDF_DIR / request.param


def test_urdf_folder_is_not_empty() -> None:
    assert URDF_DIR / "two_link.urdf" in URDFS


def _generated_path(folder: Path, text: str) -> Path:
    path = folder / "arm.urdf"
    path.write_text(text)
    return path


# -- accelerations --------------------------------------------------------------------------------
def test_aba_matches_pybullet(urdf: Path) -> None:
    arm = load_arm(urdf)
    n, rng = arm.n_joints, np.random.default_rng(len(urdf.name))
    q = rng.uniform(arm.lower, arm.upper, (25, n))
    dq = rng.uniform(-3.0, 3.0, (25, n))
    tau = rng.uniform(-5.0, 5.0, (25, n))
    ours = arm.forward_dynamics(q, dq, tau)
    worst = 0.0
    with bullet(urdf) as (client, body, movable):
        names = [p.getJointInfo(body, j, physicsClientId=client)[1].decode() for j in movable]
        assert names == arm.joint_names  # the same joints in the same order
        for k in range(len(q)):
            m, h = bullet_mass_bias(client, body, q[k], dq[k])
            theirs = np.linalg.solve(m, tau[k] - h)
            err = np.abs(theirs - ours[k]).max() / max(np.abs(theirs).max(), 1.0)
            worst = max(worst, err)
    assert worst < ACCEL_RTOL, worst


def test_mass_matrix_and_bias_match_pybullet(urdf: Path) -> None:
    arm = load_arm(urdf)
    model, data = arm.model, arm.model.createData()
    n, rng = arm.n_joints, np.random.default_rng(1 + len(urdf.name))
    with bullet(urdf) as (client, body, _):
        for _ in range(10):
            q, dq = rng.uniform(arm.lower, arm.upper), rng.uniform(-3.0, 3.0, n)
            m, h = bullet_mass_bias(client, body, q, dq)
            ours = pin.crba(model, data, q)
            ours = np.triu(ours) + np.triu(ours, 1).T
            np.testing.assert_allclose(m, ours, rtol=1e-10, atol=1e-12)
            bias = pin.rnea(model, data, q, dq, np.zeros(n))
            np.testing.assert_allclose(h, bias, rtol=1e-9, atol=1e-11 * (1 + np.abs(bias).max()))


def test_pybullet_setup_is_needed(tmp_path: Path) -> None:
    """The comparison is not vacuous: massless links left at PyBullet's 1 kg default change
    the accelerations."""
    path = _generated_path(tmp_path, random_chain(3, 1, tip_mass=0.0))
    arm = load_arm(path)
    q, dq, tau = np.array([0.3, -0.5, 1.0]), np.array([1.0, -2.0, 0.5]), np.array([1.0, 0.5, -0.2])
    ours = arm.forward_dynamics(q, dq, tau)
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(
            str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
        )
        p.setGravity(0, 0, 0, physicsClientId=client)
        movable = [
            j
            for j in range(p.getNumJoints(body, physicsClientId=client))
            if p.getJointInfo(body, j, physicsClientId=client)[2] != p.JOINT_FIXED
        ]
        assert len(movable) == 3
        m, h = bullet_mass_bias(client, body, q, dq)
        naive = np.linalg.solve(m, tau - h)
    finally:
        p.disconnect(client)
    assert np.abs(naive - ours).max() > 1e-3 * np.abs(ours).max()


# -- trajectories ----------------------------------------------------------------------------------
def _scene(urdf: Path, dt: float, substeps: int, goal=(0.3, 0.2)):
    table = {
        "name": "free",
        "urdf": urdf.name,
        "sim": {"dt": dt, "substeps": substeps, "max_steps": 10**6},
        "goal": {"position": list(goal), "tolerance": 0.01},
    }
    return scene_from_table(table, base=urdf.parent)


def simulate(urdf: Path, q0, dq0, tau, dt: float, steps: int, substeps: int = 10):
    """``BatchSim`` states ``(steps + 1, 2, n)`` under a constant torque, one per control step."""
    scene = _scene(urdf, dt, substeps)
    sim = BatchSim(scene, batch=1, mode="torque")
    sim.set_state(0, np.asarray(q0, float), np.asarray(dq0, float))
    out = [np.stack([sim.q[0], sim.dq[0]])]
    for _ in range(steps):
        result = sim.step(np.asarray(tau, float)[None])
        assert result.event[0] == NONE or result.event[0] == 1  # passing the goal is harmless
        out.append(np.stack([sim.q[0], sim.dq[0]]))
    return scene.arm, np.array(out)


def euler(arm: Arm, q0, dq0, tau, dt: float, steps: int, substeps: int = 10, implicit=True):
    """Reference integrators: semi-implicit (``implicit``) or explicit Euler."""
    q, dq, tau = (np.array(x, dtype=float) for x in (q0, dq0, tau))
    out = [np.stack([q, dq])]
    for _ in range(steps):
        for _ in range(substeps):
            ddq = arm.forward_dynamics(q, dq, tau)
            if implicit:
                dq = dq + dt * ddq
                q = q + dt * dq
            else:
                q, dq = q + dt * dq, dq + dt * ddq
        out.append(np.stack([q, dq]))
    return np.array(out)


def bullet_trajectory(urdf: Path, q0, dq0, tau, dt: float, steps: int, substeps: int = 10):
    with bullet(urdf, dt) as (client, body, movable):
        for j, a, v in zip(movable, q0, dq0, strict=True):
            p.resetJointState(body, j, float(a), float(v), physicsClientId=client)

        def state():
            s = p.getJointStates(body, movable, physicsClientId=client)
            return np.array([[x[0] for x in s], [x[1] for x in s]])

        out = [state()]
        for _ in range(steps):
            for _ in range(substeps):  # torques hold for one step only: set them every step
                p.setJointMotorControlArray(
                    body, movable, p.TORQUE_CONTROL, forces=_floats(tau), physicsClientId=client
                )
                p.stepSimulation(physicsClientId=client)
            out.append(state())
    return np.array(out)


TRAJECTORIES = {
    "two_link": (URDF_DIR / "two_link.urdf", [0.3, -0.5], [0.5, -0.8], [0.05, -0.03]),
    "chain3": (None, [0.2, -0.4, 0.6], [0.8, -0.5, 1.0], [0.02, 0.01, -0.01]),
    "chain4": (None, [0.1, 0.3, -0.3, 0.2], [0.4, -0.6, 0.5, -0.5], [0.03, 0.0, 0.01, -0.01]),
}


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_trajectory_matches_pybullet(tmp_path: Path, name: str) -> None:
    urdf, q0, dq0, tau = TRAJECTORIES[name]
    if urdf is None:
        urdf = _generated_path(tmp_path, random_chain(len(q0), 3, tip_mass=0.1))
    dt, steps = 0.001, 50  # 0.5 s
    arm, ours = simulate(urdf, q0, dq0, tau, dt, steps)
    theirs = bullet_trajectory(urdf, q0, dq0, tau, dt, steps)
    assert np.abs(ours[-1, 0] - ours[0, 0]).max() > 0.2  # the arm really moved
    assert np.abs(ours[:, 1]).max() < 10.0  # far below PyBullet's 100 rad/s clamp
    assert (ours[:, 0] > arm.lower).all() and (ours[:, 0] < arm.upper).all()
    divergence = np.abs(ours - theirs).max()
    assert divergence < 1e-10, divergence
    # PyBullet's step is semi-implicit Euler, as armrl's: explicit Euler is far off
    np.testing.assert_allclose(euler(arm, q0, dq0, tau, dt, steps), ours, rtol=0, atol=1e-12)
    explicit = np.abs(euler(arm, q0, dq0, tau, dt, steps, implicit=False) - theirs).max()
    assert explicit > 1e-5 > 1e3 * divergence, explicit


# -- energy ---------------------------------------------------------------------------------------
def _energy_arm(folder: Path) -> Path:
    """A 3-link arm with limits so wide that it can spin freely for seconds."""
    return _generated_path(
        folder, chain_urdf([0.5, 0.4, 0.3], [1.0, 0.7, 0.4], lower=-1000.0, upper=1000.0)
    )


def _energies(urdf: Path, q0, dq0, tau, dt: float, duration: float):
    steps = round(duration / (10 * dt))
    arm, states = simulate(urdf, q0, dq0, tau, dt, steps)
    energy = np.array([arm.kinetic_energy(q, dq) for q, dq in states])
    return energy, states


Q0, DQ0 = [0.3, -0.5, 1.0], [2.0, -3.0, 4.0]


def test_kinetic_energy_conserved_without_torque(tmp_path: Path) -> None:
    urdf = _energy_arm(tmp_path)
    energy, states = _energies(urdf, Q0, DQ0, [0.0] * 3, dt=0.001, duration=2.0)
    assert np.abs(states[-1, 0] - states[0, 0]).max() > 2.0  # the links really turned
    drift = np.abs(energy / energy[0] - 1).max()
    assert drift < 0.01, drift  # measured 0.0023
    # the drift is the integrator's, first order in dt
    half, _ = _energies(urdf, Q0, DQ0, [0.0] * 3, dt=0.0005, duration=2.0)
    ratio = np.abs(half / half[0] - 1).max() / drift
    assert 0.4 < ratio < 0.6, ratio


def test_work_energy_balance_with_constant_torque(tmp_path: Path) -> None:
    urdf = _energy_arm(tmp_path)
    tau = np.array([0.1, -0.05, 0.02])

    def imbalance(dt: float) -> float:
        energy, states = _energies(urdf, Q0, DQ0, tau, dt=dt, duration=2.0)
        work = (states[:, 0] - states[0, 0]) @ tau  # exact for a constant torque
        assert np.abs(work).max() > 0.3 * energy[0]  # the torques do real work
        assert np.abs(states[:, 1]).max() < 10.0
        return np.abs(energy - energy[0] - work).max() / energy.max()

    coarse = imbalance(0.001)
    assert coarse < 0.01, coarse  # measured 0.0028
    assert 0.4 < imbalance(0.0005) / coarse < 0.6


def test_zero_state_stays_at_rest(tmp_path: Path) -> None:
    urdf = _energy_arm(tmp_path)
    energy, states = _energies(urdf, Q0, [0.0] * 3, [0.0] * 3, dt=0.005, duration=0.5)
    assert (energy == 0.0).all()
    np.testing.assert_array_equal(states[-1], states[0])
