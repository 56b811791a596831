"""The dynamics part: joint accelerations on the states armrl's trajectories visit, and the
trajectories themselves, armrl's :class:`~armrl.sim.batch.BatchSim` against PyBullet (and
MuJoCo)."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from armrl.model.scene import PDConfig, Scene
from armrl.sim import BLOWUP, COLLISION, JOINT_LIMIT, BatchSim
from armrl.tools.crosscheck.engines import Bullet, MuJoCo, dynamics_copy
from armrl.tools.crosscheck.inputs import sample_q

START_SPEED = 2.0  # rad/s: random start velocities are uniform in +-START_SPEED
TORQUE_ACCEL = 4.0  # rad/s^2: random torques are up to this times a joint's effective inertia
POSITION_FRACTION = 0.2  # random set-point changes are up to this times sim.max_position_change
NUDGE = 1e-12  # rad: start change whose growth shows how chaotic the trajectories are
CHECKPOINTS = (0.1, 0.5)  # s, besides the tolerance's horizon and the whole duration


def _pd_torque(pd: PDConfig, error, dq, effort) -> np.ndarray:
    """The PD law of Eq. 7, ``tau = clip(k1 (target - q) - k2 dq, +-effort)``, of the
    position error ``error = target - q``."""
    # Eq. 7, deliberately independent of armrl.sim's copy: this is what is being checked
    return np.clip(pd.k1 * error - pd.k2 * dq, -effort, effort)


def _armrl_run(scene: Scene, mode: str, q0, dq0, actions):
    """States ``(S + 1, 2, K, n)`` of BatchSim and the last valid control step of each lane.

    Its own loop, not :func:`armrl.train.loop.step_loop`: the check replays fixed actions
    from fixed states through ended trials, with no agent and no restarts."""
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
                    tau = _pd_torque(cfg.pd, target - q, dq, effort)
                else:
                    tau = action
                engine.step(tau)
            out[s + 1, :, lane] = engine.state()
    return out


def _divergence(ours, theirs, last, checkpoints, wrap) -> list[dict]:
    """Largest ``|q|`` and ``|dq|`` differences up to each checkpoint control step; the
    angles of joints without limits (``wrap`` ``(n,)``), which armrl keeps in
    ``[-pi, pi)``, are compared the short way round."""
    steps = ours.shape[0] - 1
    valid = np.arange(steps + 1)[:, None] <= last[None, :]  # (S + 1, K)
    delta = ours - theirs
    delta[:, 0, :, wrap] = (delta[:, 0, :, wrap] + np.pi) % (2 * np.pi) - np.pi
    diff = np.where(valid[:, None, :, None], np.abs(delta), 0.0).max(axis=3)  # (S+1, 2, K)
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
            tau = _pd_torque(cfg.pd, actions[s, lanes], dq, effort)
        else:
            tau = actions[s, lanes]
        qs.append(q)
        dqs.append(dq)
        taus.append(tau)
    return np.concatenate(qs), np.concatenate(dqs), np.concatenate(taus)


def _relative_error(ours: np.ndarray, theirs: np.ndarray) -> float:
    scale = np.maximum(np.abs(theirs).max(axis=1), 1.0)
    return float((np.abs(ours - theirs).max(axis=1) / scale).max()) if len(ours) else 0.0


def check_dynamics(
    scene: Scene, trajectories: int, seconds: float, horizon: float, rng, perturb, mujoco
) -> dict:
    """Accelerations and ``trajectories`` trajectories of ``seconds`` s of armrl's simulator
    against PyBullet's (and MuJoCo's, when ``mujoco`` is its module), judged up to
    ``horizon``; the report's ``dynamics`` part."""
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
        path = dynamics_copy(scene.arm.path, Path(folder))
        free_cfg = dataclasses.replace(
            cfg,
            obstacles=(),
            package_dirs=(),  # relative to the scene file: the scene's whole list instead
            sim=dataclasses.replace(cfg.sim, max_steps=10**12),
        )
        free = Scene(free_cfg, path=scene.path, urdf=path, package_dirs=scene.package_dirs)
        arm, n, effort = free.arm, free.arm.n_joints, free.arm.effort
        wrap = arm.continuous
        q0 = sample_q(scene.arm, rng, trajectories)
        dq0 = rng.uniform(-START_SPEED, START_SPEED, (trajectories, n))
        # effective inertia of each joint with the others free: 1 / diag(M^-1) at q = 0
        mass = pin.crba(arm.model, arm.data, np.zeros(n))
        mass = np.triu(mass) + np.triu(mass, 1).T
        torque_max = np.minimum(effort, TORQUE_ACCEL / np.diag(np.linalg.inv(mass)))
        torques = rng.uniform(-torque_max, torque_max, (steps, trajectories, n))
        change = POSITION_FRACTION * cfg.sim.max_position_change
        changes = rng.uniform(-change, change, (steps, trajectories, n))
        bullet = Bullet(path, arm, cfg.sim.dt, cfg.sim.gravity, perturb)
        engine_mj = None
        if mujoco is not None:
            try:
                engine_mj = MuJoCo(mujoco, path, arm, cfg.sim.dt, cfg.sim.gravity)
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
                growth = _divergence(ours, nudged, np.minimum(last, last_nudged), checkpoints, wrap)
                entry = {
                    "ended_early": int((last < steps).sum()),
                    "nudge_growth": [
                        {"t": r["t"], "q": r["q"] / NUDGE, "dq": r["dq"] / NUDGE} for r in growth
                    ],
                    "max_speed": float(np.abs(ours[:, 1]).max()),
                    "max_angle_change": float(np.abs(ours[:, 0] - ours[0, 0]).max()),
                    "pybullet": _divergence(ours, theirs, last, checkpoints, wrap),
                }
                if engine_mj is not None:
                    theirs = _other_run(engine_mj, free, mode, q0, dq0, actions, effort)
                    entry["mujoco"] = _divergence(ours, theirs, last, checkpoints, wrap)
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
