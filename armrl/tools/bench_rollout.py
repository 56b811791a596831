"""MuJoCo's batched rollout in ``armrl bench``: the fastest peer, on armrl's thread counts.

``mujoco.rollout`` steps many copies of one model from given states under open-loop
controls, in C++, on a pool of threads: what a user who wants raw batched physics would
pick instead of armrl's simulator.  The bench rolls out the scene's own arm, converted from
its URDF by MuJoCo's URDF compiler exactly as ``armrl crosscheck`` converts it (the
:class:`~armrl.tools.crosscheck.MuJoCo` engine: the same time step ``sim.dt``, gravity and
semi-implicit Euler, no contacts or joint limits, no damping), with the random torques of
the simulator cases (``+-`` :data:`armrl.tools.bench.TORQUE_RANGE` Nm, a new one every
substep).  It counts arm control-steps of ``sim.substeps`` physics steps, as the simulator
cases do.  It covers the dynamics only: armrl's step also checks the joint limits, the
speeds and collisions with the obstacles after every substep, and computes events and
rewards (PyBullet's row has the same convention).

Each batch is measured on one thread and on every usable core (``nthread`` of
:func:`armrl.sim.threads.cores`), beside armrl's torque step of the same batch on the same
number of threads (``BatchSim(threads=...)``, which keeps a batch of fewer than
``2 * MIN_LANES_PER_THREAD`` lanes on one thread, :mod:`armrl.sim.planar`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from armrl.model.scene import Scene
from armrl.sim.threads import cores

BATCHES = (32, 256, 2048)  # 2048: where armrl's step splits over 2 threads
THREADS = (1, 0)  # one thread, and 0: every usable core
CHUNK = 256  # arm control-steps per call, as the simulator cases: CHUNK // B steps of B arms


class RolloutCase:
    """``mujoco.rollout`` of ``batch`` arms for ``CHUNK // batch`` control steps a call on
    ``threads`` threads (0: every core); a call returns the arm control-steps it took."""

    def __init__(self, scene: Scene, batch: int, threads: int, torques: float) -> None:
        import mujoco
        from mujoco import rollout

        from armrl.tools.crosscheck import MuJoCo, dynamics_copy

        cfg = scene.config.sim
        self.folder = tempfile.TemporaryDirectory(prefix="armrl-bench-mujoco-")
        path = dynamics_copy(scene.arm.path, Path(self.folder.name))
        engine = MuJoCo(mujoco, path, scene.arm, cfg.dt, cfg.gravity)
        self.model = model = engine.model
        self.nthread = cores() if threads == 0 else threads
        self.label = f"rollout_mujoco_{batch}_t{threads}"
        self.steps = max(1, CHUNK // batch)
        self.nstep = nstep = self.steps * cfg.substeps
        rng = np.random.default_rng(2)
        n = scene.arm.n_joints
        self.control = np.zeros((batch, nstep, model.nv))
        self.control[:, :, engine.dof] = rng.uniform(-torques, torques, (batch, nstep, n))
        self.spec = int(mujoco.mjtState.mjSTATE_QFRC_APPLIED)
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.initial = np.empty((batch, mujoco.mj_stateSize(model, full)))
        for k, q in enumerate(rng.uniform(scene.arm.lower, scene.arm.upper, (batch, n))):
            engine.set_state(q, np.zeros(n))
            mujoco.mj_getState(model, engine.data, self.initial[k], full)
        self.state = np.empty((batch, nstep, self.initial.shape[1]))
        self.data = [mujoco.MjData(model) for _ in range(self.nthread)]
        self.models = [model] * batch  # skip_checks wants them listed, one a rollout
        # nthread 0: no pool, the rollout runs on the calling thread
        self.pool = rollout.Rollout(nthread=0 if self.nthread == 1 else self.nthread)
        self.batch = batch
        self.info = {
            "batch": batch,
            "threads": self.nthread,
            "substeps": cfg.substeps,
            "timestep": float(model.opt.timestep),
            "obstacles": 0,
        }

    def __call__(self) -> int:
        self.pool.rollout(
            self.models,
            self.data,
            self.initial,
            self.control,
            control_spec=self.spec,
            nstep=self.nstep,
            state=self.state,
            skip_checks=True,
        )
        return self.batch * self.steps

    def close(self) -> None:
        self.pool.close()
        self.folder.cleanup()


def cases(
    scene: Scene, torques: float, armrl_case: Callable[[int, int], object], log
) -> tuple[list, list, dict | None]:
    """The MuJoCo rollout cases and armrl's at the same batches and threads.

    ``armrl_case(batch, threads)`` builds armrl's torque step of ``batch`` arms on
    ``threads`` threads (the bench's simulator case).  Returns ``(mujoco_cases,
    armrl_cases, skipped)``: with MuJoCo missing, no cases and ``skipped`` says why."""
    try:
        import mujoco  # noqa: F401
        from mujoco import rollout  # noqa: F401
    except ImportError as exc:
        log(f"mujoco rollout: skipped ({exc})")
        return [], [], {"skipped": f"ImportError: {exc}"}
    mj = [RolloutCase(scene, b, t, torques) for b in BATCHES for t in THREADS]
    ours = [armrl_case(b, t) for b in BATCHES for t in THREADS]
    return mj, ours, None


def result(mj: list, ours: list, best: dict[str, float], skipped: dict | None) -> dict:
    """The rollout section of the bench's JSON: per batch and thread count MuJoCo's rate,
    armrl's and armrl's over MuJoCo's (``armrl_label`` names armrl's case)."""
    if skipped:
        return skipped
    from importlib import metadata

    rows = []
    for c, armrl in zip(mj, ours, strict=True):  # both in the order of BATCHES x THREADS
        label, rate = armrl.label, best[c.label]
        rows.append(
            {
                **c.info,
                "mujoco_rate": rate,
                "armrl_rate": best[label],
                "armrl_label": label,
                "ratio": best[label] / rate,
            }
        )
    return {
        "unit": "arm control-steps/s, summed over the batch",
        "versions": {"mujoco": metadata.version("mujoco")},
        "rows": rows,
    }


def format_lines(section: dict) -> list[str]:
    """The rollout section of the bench's table."""
    lines = ["", "MuJoCo rollout (the same URDF, dynamics only; arm control-steps/s)"]
    if "skipped" in section:
        return lines + [f"  skipped ({section['skipped']})"]
    lines.append(f"{'measurement':34s}{'mujoco /s':>13s}{'armrl /s':>13s}{'armrl/mujoco':>14s}")
    for r in section["rows"]:
        label = f"  B = {r['batch']}, {r['threads']} thread" + ("s" if r["threads"] > 1 else "")
        lines.append(
            f"{label:34s}{r['mujoco_rate']:13,.0f}{r['armrl_rate']:13,.0f}{r['ratio']:13.2f}x"
        )
    return lines
