"""``armrl bench``: how fast armrl simulates and learns, against its peers, in one run.

What is measured (all in this process, on this machine)
-------------------------------------------------------
1. **The simulator alone**: :meth:`armrl.sim.batch.BatchSim.step` of ``B = 1, 32, 256``
   arms of the scene, both backends (``numba``, ``pinocchio``), in both control modes:
   torque control with pre-sampled random torques (uniform in +-5 Nm), and position
   control (the PD law of Eq. 7 at every substep) with pre-sampled random position
   changes (uniform in +-``sim.max_position_change``), driven by the reference loop
   :func:`armrl.train.loop.step_loop` (act, step, tally, and new random starts from a
   :class:`~armrl.sim.starts.StartSampler` for the lanes whose trial ended, as in training)
   with an agent that plays the pre-sampled actions and does not learn.  Unit:
   *arm control-steps per second*, summed over the batch; one control step is
   ``sim.substeps`` integration steps of ``sim.dt`` with the joint-limit, collision and
   blow-up checks after each, and the goal, time-out and reward at the end.
2. **Training**: :meth:`armrl.train.trainer.Trainer.run_cycle` (everything the ``train``
   loop does per step: observe, tile-code, act, step, learn, tally, restart) for each
   of the four experiments with 1 and 32 lanes, from fresh learners, in cycles of a
   few trials, called as ``armrl train`` calls it: with a progress callback every
   :data:`armrl.train.session.PROGRESS_STEPS` control steps (here one that does nothing; the
   command line's draws a line at most five times a second).  Unit: *agent
   control-steps per second*, summed over lanes.
3. **Peers.**  Gymnasium's ``Reacher-v5`` (MuJoCo), stepped alone (``gymnasium.make``,
   so with its standard wrappers) with pre-sampled random actions and a reset at each
   episode's end; unit: env steps per second (one env step is ``frame_skip = 2``
   MuJoCo steps of 0.01 s).  Skipped, saying so, without ``gymnasium[mujoco]`` (the
   ``bench`` extra).  And PyBullet stepping the scene's URDF, set up as
   :mod:`armrl.tools.crosscheck` sets it up (the URDF's dynamics, no obstacles), with torque
   control: ``setJointMotorControlArray(TORQUE_CONTROL)`` and one ``stepSimulation``
   per armrl substep, the arm put back at a random start every ``sim.max_steps``
   control steps.  Convention: one arm control-step is ``sim.substeps``
   ``stepSimulation`` calls; the raw ``stepSimulation`` rate is reported too.
   Skipped without ``pybullet``.
4. **The Pinocchio fallback on a mesh arm**: the simulator measurement of 1. for the
   scene's arm with every collision cylinder replaced by an STL mesh of it
   (:func:`armrl.model.urdfgen.write_mesh_collision`, :data:`MESH_SIDES` facets around
   the axis, written to a temporary folder) on the Pinocchio backend, the one
   ``BatchSim(backend="auto")`` falls back to for such an arm (the compiled planar
   backend has cylinders only); same scene, batches and controls.  Each rate is also
   given as a ratio to the numba and to the Pinocchio backend on the cylinder arm in
   the same run: what a mesh arm costs.  Skipped, saying so, for a scene whose arm
   names meshes or has no collision cylinder.
5. **The Gymnasium interface** (:mod:`armrl.tools.bench_envs`): the native vector env of 256
   lanes against ``BatchSim.step`` of the same lanes, SB3's VecEnv of them,
   ``SyncVectorEnv`` of 256 ``ArmEnv`` and of 8 ``Reacher-v5``; one ``ArmEnv`` against
   ``Reacher-v5``; with the issue's targets.
6. **MuJoCo's batched rollout** (:mod:`armrl.tools.bench_rollout`): ``mujoco.rollout`` of
   the same arm, converted by MuJoCo's URDF compiler, with the same time step, substeps
   and torques, 32, 256 and 2048 arms on one thread and on every core, beside armrl's torque
   step of the same batch on the same threads.  Skipped without ``mujoco``.
7. **Ratios** of every training and simulator rate to the peers', the issue's targets
   (training with 32 lanes >= 10x Reacher, with 1 lane >= 1x Reacher; simulator with
   256 arms >= 2x PyBullet's single-arm rate) and the memory per agent against
   Table 1 (672K for AHC, 2048K for Q, read as KiB).

How
---
Every armrl measurement runs on one thread (``threads=1``), so the rates are one core's,
but for the all-core rows beside MuJoCo's rollout.
Every measurement runs for ``seconds`` of wall time after a warm-up (numba
compilation happens there) and is repeated in ``rounds`` interleaved rounds (each
round measures everything once, so a load spike from other jobs hits the peers
and armrl alike); the best round counts.  The load average before and after is
reported: on a machine shared with other jobs the ratios are the figures to trust.
"""

from __future__ import annotations

import contextlib
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from importlib import metadata

import numpy as np

from armrl.learn.agents import make_agent
from armrl.model.scene import Scene, load_scene
from armrl.model.urdfgen import write_mesh_collision
from armrl.sim import BACKENDS, BatchSim, StartSampler
from armrl.tools import bench_envs, bench_rollout
from armrl.train.loop import STEPS, step_loop
from armrl.train.presets import EXPERIMENTS, preset
from armrl.train.session import PROGRESS_STEPS
from armrl.train.trainer import Trainer

SIM_BATCHES = (1, 32, 256)
TRAIN_LANES = (1, 32)
TABLE1_MEMORY_K = {"ahc": 672, "q": 2048}  # Table 1: memory per agent, K = 1024 bytes
TORQUE_RANGE = 5.0  # Nm: the random torques of the simulator and PyBullet measurements
SIM_CONTROLS = ("torque", "position")
SIM_CHUNK = 256  # arm control-steps per call of a simulator case: 256 // B steps of B arms
TRAIN_TRIALS = {1: 40, 32: 8}  # trials per lane and cycle of the training measurements
MESH_SIDES = 32  # facets around the axis of each link's STL mesh: 128 triangles per link
TARGETS = (
    # (name, numerator key, denominator key, minimum ratio)
    ("training, 32 lanes / Reacher-v5", "training_32", "reacher", 10.0),
    ("training, 1 lane / Reacher-v5", "training_1", "reacher", 1.0),
    ("simulator, 256 arms / PyBullet", "simulator_numba_torque_256", "pybullet", 2.0),
)


# -- timing ---------------------------------------------------------------------------------------
def _rate(step: Callable[[], int], seconds: float) -> float:
    """Units per second of ``step`` (which returns the units it did), called for ``seconds``."""
    done = 0
    started = time.perf_counter()
    while True:
        done += step()
        elapsed = time.perf_counter() - started
        if elapsed >= seconds:
            return done / elapsed


class _Replay:
    """An agent for :func:`~armrl.train.loop.step_loop` that does not learn: it plays
    pre-sampled actions ``(K, B, n)`` in turn, whatever it observes."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions, self.k = actions, 0

    def act(self, obs: np.ndarray, greedy: bool = False, active: np.ndarray | None = None):
        """The next ``(B, n)`` actions."""
        action = self.actions[self.k % len(self.actions)]
        self.k += 1
        return action


class _SimCase:
    """:func:`~armrl.train.loop.step_loop` of ``batch`` arms with restarts: arm
    control-steps per call.

    ``control`` ``"torque"``: random torques in +-:data:`TORQUE_RANGE`; ``"position"``:
    random position changes in +-``sim.max_position_change`` (the PD law of Eq. 7).  A call
    runs :data:`SIM_CHUNK` ``// batch`` control steps of every lane (at least one): no lane
    ends its trials (the target is never reached), and after the last step the loop's
    ``on_step`` hook retires them all.
    """

    def __init__(
        self,
        scene: Scene,
        backend: str,
        batch: int,
        control: str = "torque",
        prefix: str = "",
        threads: int = 1,
    ) -> None:
        self.label = f"{prefix}simulator_{backend}_{control}_{batch}"
        self.sim = sim = BatchSim(scene, batch, control, threads=threads, backend=backend)
        self.sampler = StartSampler(sim, [np.random.default_rng([7, k]) for k in range(batch)])
        self.sampler.reset(np.arange(batch))
        rng = np.random.default_rng(1)
        bound = TORQUE_RANGE if control == "torque" else scene.config.sim.max_position_change
        self.agent = _Replay(rng.uniform(-bound, bound, (64, batch, sim.n)))
        self.chunk = max(1, SIM_CHUNK // batch)
        self.trials = np.zeros(batch, dtype=np.int64)
        self.info = {"backend": backend, "control": control, "batch": batch}

    def __call__(self) -> int:
        """One chunk of control steps of every lane; the arm control-steps it took."""
        active = np.ones(self.sim.batch, dtype=bool)
        counts = np.zeros((self.sim.batch, 7))

        def stop(trials: int, successes: int) -> None:
            active[:] = False

        never = np.iinfo(np.int64).max  # trials to end: the lanes run until stop
        step_loop(self.sim, self.sampler, self.agent, active, self.trials, counts, never,
                  on_step=stop, every=self.chunk)  # fmt: skip
        return int(counts[:, STEPS].sum())


def _mesh_scene(scene: Scene, folder: str) -> Scene:
    """``scene`` with its arm's collision cylinders replaced by STL meshes written into
    ``folder`` (:func:`armrl.model.urdfgen.write_mesh_collision`)."""
    urdf = write_mesh_collision(scene.arm.path, folder, MESH_SIDES)
    base = scene.path.parent if scene.path is not None else None
    return Scene(
        scene.config, base=base, path=scene.path, urdf=urdf, package_dirs=scene.package_dirs
    )


def _mesh_cases(scene: Scene, folder: str) -> tuple[list[_SimCase], dict]:
    """The simulator cases of the mesh arm on the Pinocchio backend and what they step."""
    mesh = _mesh_scene(scene, folder)
    triangles = [
        int(g.geometry.num_tris)
        for g in mesh.arm.collision_model.geometryObjects
        if g.parentJoint != 0
    ]
    cases = [
        _SimCase(mesh, "pinocchio", n, c, prefix="mesh_") for c in SIM_CONTROLS for n in SIM_BATCHES
    ]
    info = {
        "arm": f"{scene.arm.path.name} with STL collision meshes of its cylinders",
        "sides": MESH_SIDES,
        "triangles_per_link": triangles,
    }
    return cases, info


class _TrainCase:
    """``Trainer.run_cycle`` of one experiment as ``armrl train`` calls it (a progress
    callback every :data:`armrl.train.session.PROGRESS_STEPS` steps): agent control-steps
    per cycle."""

    def __init__(self, scene: Scene, experiment: str, lanes: int) -> None:
        self.label = f"training_{experiment}_{lanes}"
        trials = TRAIN_TRIALS.get(lanes, 8)
        config = preset(experiment, seeds=lanes, trials=trials, threads=1)
        self.trainer = Trainer(config, scene)
        self.every = PROGRESS_STEPS
        self.info = {
            "experiment": experiment,
            "lanes": lanes,
            "trials_per_cycle": trials,
            "callback_every": PROGRESS_STEPS,
        }

    @staticmethod
    def _progress(trials: int, successes: int) -> None:
        """The progress callback, minus the line on the terminal."""

    def __call__(self) -> int:
        before = self.trainer.total_steps
        self.trainer.run_cycle(self._progress, self.every)
        return self.trainer.total_steps - before


class _ReacherCase:
    """Gymnasium ``Reacher-v5`` stepped alone: env steps per call."""

    label = "reacher"

    def __init__(self) -> None:
        import gymnasium

        self.env = env = gymnasium.make("Reacher-v5")
        env.reset(seed=0)
        env.action_space.seed(0)
        self.actions = [env.action_space.sample() for _ in range(4096)]
        self.k = 0
        unwrapped = env.unwrapped
        self.info = {
            "unit": "env steps/s",
            "frame_skip": int(unwrapped.frame_skip),
            "timestep": float(unwrapped.model.opt.timestep),
            "versions": _versions("gymnasium", "mujoco"),
        }

    def __call__(self) -> int:
        _, _, terminated, truncated, _ = self.env.step(self.actions[self.k % 4096])
        self.k += 1
        if terminated or truncated:
            self.env.reset()
        return 1

    def close(self) -> None:
        self.env.close()


class _BulletCase:
    """PyBullet stepping the scene's URDF with torque control: ``stepSimulation`` calls
    per call (one armrl control step)."""

    label = "pybullet"

    def __init__(self, scene: Scene) -> None:
        from armrl.tools.crosscheck import Bullet, Perturbation

        cfg = scene.config.sim
        self.bullet = Bullet(scene.arm.path, scene.arm, cfg.dt, cfg.gravity, Perturbation())
        self.substeps, self.max_steps = cfg.substeps, cfg.max_steps
        rng = np.random.default_rng(2)
        n = scene.arm.n_joints
        self.torques = rng.uniform(-TORQUE_RANGE, TORQUE_RANGE, (64, n)).tolist()
        self.starts = rng.uniform(scene.arm.lower, scene.arm.upper, (64, n))
        self.k = 0
        p = self.bullet.p
        self.info = {
            "unit": "arm control-steps/s (one = sim.substeps stepSimulation calls)",
            "substeps": self.substeps,
            "obstacles": 0,
            "versions": _versions("pybullet"),
        }
        self._call = (p.setJointMotorControlArray, p.stepSimulation, p.TORQUE_CONTROL)

    def __call__(self) -> int:
        set_torques, step, mode = self._call
        b = self.bullet
        if self.k % self.max_steps == 0:  # a new trial
            b.set_state(self.starts[(self.k // self.max_steps) % 64])
        for s in range(self.substeps):
            tau = self.torques[(self.k + s) % 64]
            set_torques(b.body, b.movable, mode, forces=tau, physicsClientId=b.client)
            step(physicsClientId=b.client)
        self.k += 1
        return self.substeps

    def close(self) -> None:
        self.bullet.close()


# -- the run --------------------------------------------------------------------------------------
def _versions(*names: str) -> dict[str, str]:
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> dict:
    """The machine and software the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "versions": _versions("numpy", "numba", "pin", "gymnasium", "mujoco", "pybullet"),
    }


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def run_bench(
    quick: bool = False,
    seconds: float | None = None,
    rounds: int | None = None,
    scene: Scene | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Measure everything of the module docstring and return it as a JSON-ready dict.

    Parameters
    ----------
    quick
        Short measurements (0.15 s, one round) instead of 1 s in three rounds.
    seconds, rounds
        Override the duration of each measurement and the number of rounds.
    scene
        The scene (default: the packaged paper scene).
    log
        Receives a line per measurement (progress).

    Returns
    -------
    dict
        ``machine``, ``settings``, ``simulator``, ``training`` and ``peers`` (rates),
        ``mesh`` (the Pinocchio fallback on the mesh arm: what it steps and its rows, each
        with its ratios to the cylinder arm's backends; or ``skipped``), ``ratios`` (every
        armrl rate over every peer's), ``interface`` (:func:`armrl.tools.bench_envs.result`),
        ``targets`` and ``memory``.
    """
    seconds = seconds if seconds is not None else (0.15 if quick else 1.0)
    rounds = rounds if rounds is not None else (1 if quick else 3)
    log = log or (lambda line: None)
    scene = scene or load_scene()
    load_before = _loadavg()
    cases: list = [
        _SimCase(scene, b, n, c) for c in SIM_CONTROLS for b in BACKENDS for n in SIM_BATCHES
    ]
    cases += [_TrainCase(scene, e, n) for e in EXPERIMENTS for n in TRAIN_LANES]
    folder = tempfile.TemporaryDirectory(prefix="armrl-bench-mesh-")
    try:
        mesh_cases, mesh = _mesh_cases(scene, folder.name)
        cases += mesh_cases
    except ValueError as exc:  # the scene's arm names meshes or has no cylinder
        mesh_cases, mesh = [], {"skipped": str(exc)}
        log(f"mesh: skipped ({exc})")
    peers: dict[str, dict] = {}
    for name, make in (("reacher", _ReacherCase), ("pybullet", lambda: _BulletCase(scene))):
        try:
            cases.append(make())
        except Exception as exc:  # a peer that is not installed or fails to start
            peers[name] = {"skipped": f"{type(exc).__name__}: {exc}"}
            log(f"{name}: skipped ({type(exc).__name__}: {exc})")
    env_cases, env_skipped = bench_envs.cases(scene, log)
    cases += env_cases
    rollouts, threaded, rollout_skipped = bench_rollout.cases(
        scene,
        TORQUE_RANGE,
        lambda b, t: _SimCase(scene, "numba", b, "torque", prefix=f"threads{t}_", threads=t),
        log,
    )
    cases += rollouts + threaded
    for case in cases:  # warm-up: numba compilation, caches, first allocations
        _rate(case, min(seconds, 0.1))
    best: dict[str, float] = {}
    for r in range(rounds):
        for case in cases:
            rate = _rate(case, seconds)
            best[case.label] = max(best.get(case.label, 0.0), rate)
            log(f"round {r + 1}/{rounds}  {case.label:28s} {rate:12.0f}/s")
    for case in cases:
        if hasattr(case, "close"):
            case.close()
    folder.cleanup()
    simulator = [
        {**c.info, "rate": best[c.label], "unit": "arm control-steps/s"}
        for c in cases
        if isinstance(c, _SimCase) and c not in mesh_cases and c not in threaded
    ]
    if mesh_cases:
        mesh["rows"] = [_mesh_row(c.info, best[c.label], best) for c in mesh_cases]
    training = [
        {**c.info, "rate": best[c.label], "unit": "agent control-steps/s, summed over lanes"}
        for c in cases
        if isinstance(c, _TrainCase)
    ]
    for c in cases:
        if isinstance(c, _ReacherCase):
            peers["reacher"] = {**c.info, "rate": best[c.label]}
        elif isinstance(c, _BulletCase):
            raw = best[c.label]
            peers["pybullet"] = {**c.info, "rate": raw / c.substeps, "step_simulation_rate": raw}
    result = {
        "machine": machine(),
        "settings": {
            "quick": quick,
            "seconds": seconds,
            "rounds": rounds,
            "scene": scene.config.name,
            "dt": scene.config.sim.dt,
            "substeps": scene.config.sim.substeps,
            "loadavg_before": load_before,
            "loadavg_after": _loadavg(),
        },
        "simulator": simulator,
        "training": training,
        "peers": peers,
        "mesh": mesh,
    }
    result["ratios"] = ratios(result)
    reacher = peers.get("reacher", {}).get("rate")
    result["interface"] = bench_envs.result(env_cases, best, env_skipped, reacher)
    result["rollout"] = bench_rollout.result(rollouts, threaded, best, rollout_skipped)
    result["targets"] = targets(result) + result["interface"]["targets"]
    result["memory"] = memory(scene)
    return result


def _mesh_row(info: dict, rate: float, best: dict[str, float]) -> dict:
    """A row of the mesh arm: its rate and its ratios to the cylinder arm's backends at the
    same batch and control (``None`` where one was not measured)."""
    row = {**info, "rate": rate, "unit": "arm control-steps/s"}
    for backend in BACKENDS:
        cylinder = best.get(f"simulator_{backend}_{info['control']}_{info['batch']}")
        row[f"ratio_to_{backend}_cylinders"] = rate / cylinder if cylinder else None
    return row


def _rates(result: dict) -> dict[str, float]:
    """Every armrl rate by key: ``simulator_<backend>_<control>_<B>``,
    ``training_<exp>_<lanes>`` and ``training_<lanes>`` (the slowest experiment)."""
    out = {_sim_key(s): s["rate"] for s in result["simulator"]}
    for t in result["training"]:
        out[f"training_{t['experiment']}_{t['lanes']}"] = t["rate"]
    for lanes in sorted({t["lanes"] for t in result["training"]}):
        out[f"training_{lanes}"] = min(t["rate"] for t in result["training"] if t["lanes"] == lanes)
    return out


def _sim_key(row: dict) -> str:
    """``simulator_<backend>_<control>_<B>`` of a simulator row."""
    return f"simulator_{row['backend']}_{row['control']}_{row['batch']}"


def ratios(result: dict) -> dict[str, dict[str, float | None]]:
    """``{armrl key: {peer: armrl rate / peer rate}}`` (``None`` for a skipped peer)."""
    peers = {name: p.get("rate") for name, p in result["peers"].items()}
    return {
        key: {name: (rate / peer if peer else None) for name, peer in peers.items()}
        for key, rate in _rates(result).items()
    }


def targets(result: dict) -> list[dict]:
    """The issue's targets: measured ratio, minimum, met (``None`` if a peer is missing)."""
    rows = []
    for name, key, peer, minimum in TARGETS:
        value = result["ratios"].get(key, {}).get(peer)
        met = None if value is None else bool(value >= minimum)
        rows.append(
            {"name": name, "key": key, "peer": peer, "ratio": value, "minimum": minimum, "met": met}
        )
    return rows


def memory(scene: Scene) -> list[dict]:
    """Bytes per agent (weights and eligibility queue) of each experiment against Table 1."""
    rows = []
    for name in EXPERIMENTS:
        agent = make_agent(
            preset(name).agent, scene.arm.lower, scene.arm.upper, np.arange(1), scene.arm.continuous
        )
        paper = TABLE1_MEMORY_K[agent.kind] * 1024
        rows.append(
            {
                "experiment": name,
                "bytes": agent.memory_bytes,
                "table1_bytes": paper,
                "fraction_of_table1": agent.memory_bytes / paper,
            }
        )
    return rows


def format_table(result: dict) -> str:
    """The result as the plain-text table ``armrl bench`` prints."""
    m, st = result["machine"], result["settings"]
    v = m["versions"]
    lines = [
        f"armrl bench on {m['nproc']} x {m['cpu']}, Python {m['python']}, numpy "
        f"{v['numpy']}, numba {v['numba']}, pin {v['pin']}",
        f"scene {st['scene']}: dt {st['dt']} s x {st['substeps']} substeps per control step; "
        f"{st['rounds']} round(s) of {st['seconds']} s, best kept; load average "
        f"{st['loadavg_before']} -> {st['loadavg_after']}",
        "",
    ]
    peers = result["peers"]
    names = [p for p in ("reacher", "pybullet") if p in peers]
    head = f"{'measurement':34s}{'rate /s':>13s}" + "".join(f"{'/ ' + p:>12s}" for p in names)
    ratio = result["ratios"]

    def row(label: str, key: str, rate: float) -> str:
        cells = "".join(
            f"{ratio[key][p]:11.2f}x" if ratio[key].get(p) is not None else f"{'-':>12s}"
            for p in names
        )
        return f"{label:34s}{rate:13,.0f}{cells}"

    lines += ["Simulator (arm control-steps/s, summed over the batch)", head]
    for s in result["simulator"]:
        label = f"  {s['backend']:9s} {s['control']:8s} B = {s['batch']}"
        lines.append(row(label, _sim_key(s), s["rate"]))
    mesh = result.get("mesh", {})
    if "rows" in mesh:
        lines += [
            "",
            f"Mesh collision arm, Pinocchio fallback ({mesh['arm']}, "
            f"{'/'.join(map(str, mesh['triangles_per_link']))} triangles per link)",
            f"{'measurement':34s}{'rate /s':>13s}{'/ numba':>12s}{'/ pinocchio':>12s}"
            "  (same B and control, cylinder arm)",
        ]
        for m in mesh["rows"]:
            cells = "".join(
                f"{r:11.3f}x" if r is not None else f"{'-':>12s}"
                for r in (m["ratio_to_numba_cylinders"], m["ratio_to_pinocchio_cylinders"])
            )
            label = f"  {m['backend']:9s} {m['control']:8s} B = {m['batch']}"
            lines.append(f"{label:34s}{m['rate']:13,.0f}{cells}")
    elif "skipped" in mesh:
        lines += ["", f"Mesh collision arm: skipped ({mesh['skipped']})"]
    every = {t.get("callback_every") for t in result["training"]}
    call = f", progress callback every {every.pop()} steps" if len(every) == 1 else ""
    lines += ["", f"Training (agent control-steps/s, summed over lanes{call})", head]
    for t in result["training"]:
        key = f"training_{t['experiment']}_{t['lanes']}"
        lanes = f"{t['lanes']} lane" + ("s" if t["lanes"] > 1 else "")
        lines.append(row(f"  {t['experiment']:9s} {lanes}", key, t["rate"]))
    lines += ["", "Peers"]
    if "reacher" in peers and "rate" in peers["reacher"]:
        lines.append(
            f"  {'Reacher-v5 (MuJoCo), env only':32s}{peers['reacher']['rate']:13,.0f}  env steps/s"
        )
    if "pybullet" in peers and "rate" in peers["pybullet"]:
        pb = peers["pybullet"]
        lines.append(
            f"  {'PyBullet, same URDF, torque':32s}{pb['rate']:13,.0f}  arm control-"
            f"steps/s ({pb['step_simulation_rate']:,.0f} stepSimulation/s)"
        )
    for name, p in peers.items():
        if "skipped" in p:
            lines.append(f"  {name}: skipped ({p['skipped']})")
    if "interface" in result:
        lines += bench_envs.format_lines(result["interface"])
    if "rollout" in result:
        lines += bench_rollout.format_lines(result["rollout"])
    lines += ["", "Targets"]
    for t in result["targets"]:
        if t["ratio"] is None:
            lines.append(f"  {t['name']:34s}     -  (>= {t['minimum']:g}x)  peer skipped")
            continue
        verdict = "met" if t["met"] else f"MISSED by {t['minimum'] / t['ratio']:.2f}x"
        lines.append(f"  {t['name']:34s}{t['ratio']:8.2f}x  (>= {t['minimum']:g}x)  {verdict}")
    lines += ["", "Memory per agent (weights + eligibility queue)"]
    for mem in result["memory"]:
        lines.append(
            f"  {mem['experiment']:9s}{mem['bytes']:>11,d} B  = {mem['bytes'] / 1024:7.0f}K"
            f"  Table 1: {mem['table1_bytes'] // 1024}K  "
            f"({100 * mem['fraction_of_table1']:.0f} %)"
        )
    return "\n".join(lines)


def main_bench(quick: bool, as_json: bool) -> int:
    """``armrl bench``: run, print the table, or with ``as_json`` only the JSON (no table);
    progress goes to standard error."""
    import json

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    result = run_bench(quick=quick, log=log)
    print(json.dumps(result, indent=2) if as_json else format_table(result))
    return 0
