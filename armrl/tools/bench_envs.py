"""``armrl bench``'s measurements of the Gymnasium interface (:mod:`armrl.tools.bench`),
each on one thread but for the two all-core ones.

Each case is stepped with pre-sampled uniform random actions in ``[-1, 1]`` (the
normalised action spaces of :mod:`armrl.envs.spaces`), restarting trials as they end:

- ``vector_env_256``: :class:`~armrl.envs.ArmVectorEnv` of 256 lanes (``NEXT_STEP``
  autoreset), built by ``gymnasium.make_vec``; env steps per second, summed over lanes;
- ``batchsim_256``: the same 256 lanes stepped by :meth:`BatchSim.step
  <armrl.sim.BatchSim.step>` with the same scaled actions, and restarted by a
  :class:`~armrl.sim.StartSampler`: what the vector environment wraps;
- ``sb3_vec_env_256``: :class:`armrl.sb3.ArmVecEnv` of 256 lanes (skipped without SB3);
- ``sync_arm_env_256``: Gymnasium's ``SyncVectorEnv`` of 256 :class:`~armrl.envs.ArmEnv`
  (what ``make_vec`` built before the vector entry point);
- ``arm_env``: one :class:`~armrl.envs.ArmEnv`, its resets included;
- ``arm_env_make``: the same through ``gymnasium.make("armrl/TwoLinkReach-v0")``, with
  the wrappers Gymnasium adds, as ``Reacher-v5`` is timed through ``gymnasium.make``;
- ``reacher_sync_8``: ``SyncVectorEnv`` of 8 Gymnasium ``Reacher-v5`` (MuJoCo; skipped
  without it), the peer of the vector environment;
- ``envpool_reacher_256``: EnvPool's ``Reacher-v5`` (its own C++ MuJoCo task, 2 MuJoCo
  steps of 10 ms an env step, as Gymnasium's) of 256 envs in its synchronous batch mode on
  one thread, the fastest vectorised peer a user would pick (skipped without
  ``envpool``, an optional install: ``pip install envpool``).

On every usable core (:func:`armrl.sim.threads.cores`), ``vector_env_256_all`` (the vector
environment with ``threads=0``) against ``envpool_reacher_256_all`` (EnvPool with as many
threads): the ``all_cores_over`` ratio of the JSON.

:data:`TARGETS` are the issue's: the vector environment >= 10x ``SyncVectorEnv`` of 8
``Reacher-v5`` and within 2x of ``BatchSim.step`` (a ratio >= 0.5); one ``ArmEnv`` step >=
1x ``Reacher-v5``'s (the peer ``reacher`` of :mod:`armrl.tools.bench`), bare and through
``gymnasium.make`` as that peer is.
"""

from __future__ import annotations

import numpy as np

from armrl.model.scene import Scene
from armrl.sim import BatchSim, StartSampler
from armrl.sim.threads import cores

LANES = 256
TARGETS = (
    # (name, numerator, denominator, minimum ratio)
    ("vector env, 256 lanes / 8 Reacher-v5 (sync)", "vector_env_256", "reacher_sync_8", 10.0),
    ("vector env / BatchSim.step, 256 lanes", "vector_env_256", "batchsim_256", 0.5),
    ("ArmEnv step with resets / Reacher-v5", "arm_env", "reacher", 1.0),
    ("ArmEnv by gymnasium.make / Reacher-v5", "arm_env_make", "reacher", 1.0),
)


def _actions(rng: np.random.Generator, lanes: int, n: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, (64, lanes, n)).astype(np.float32)


class _VectorCase:
    """A Gymnasium vector env (or SB3 VecEnv, ``sb3``): env steps per call."""

    def __init__(self, label: str, env, n: int, sb3: bool = False) -> None:
        self.label, self.env, self.sb3 = label, env, sb3
        self.lanes = env.num_envs
        self.actions = _actions(np.random.default_rng(1), self.lanes, n)
        self.k = 0
        if sb3:
            env.seed(0)
            env.reset()
        else:
            env.reset(seed=0)

    def __call__(self) -> int:
        action = self.actions[self.k % len(self.actions)]
        self.k += 1
        if self.sb3:
            self.env.step_async(action)
            self.env.step_wait()
        else:
            self.env.step(action)
        return self.lanes

    def close(self) -> None:
        self.env.close()


class _BatchSimCase:
    """``BatchSim.step`` of the vector env's lanes and actions, restarted by a
    ``StartSampler``: arm control-steps per call."""

    label = "batchsim_256"

    def __init__(self, scene: Scene, scale: np.ndarray) -> None:
        self.sim = BatchSim(scene, LANES, "torque", threads=1)
        self.sampler = StartSampler(self.sim, [np.random.default_rng(k) for k in range(LANES)])
        self.sampler.reset(np.arange(LANES))
        self.actions = _actions(np.random.default_rng(1), LANES, self.sim.n) * scale
        self.k = 0

    def __call__(self) -> int:
        result = self.sim.step(self.actions[self.k % len(self.actions)])
        self.k += 1
        self.sampler.reset(np.flatnonzero(result.terminated | result.truncated))
        return LANES


class _EnvPoolCase:
    """EnvPool's ``Reacher-v5``, ``LANES`` envs on ``threads`` threads, stepped in its
    synchronous batch mode (it restarts its envs itself): env steps per call."""

    def __init__(self, label: str, threads: int) -> None:
        import envpool

        self.label = label
        self.env = envpool.make(
            "Reacher-v5", env_type="gymnasium", num_envs=LANES, num_threads=threads, seed=0
        )
        self.env.reset()
        self.actions = _actions(np.random.default_rng(1), LANES, 2)
        self.k = 0

    def __call__(self) -> int:
        self.env.step(self.actions[self.k % len(self.actions)])
        self.k += 1
        return LANES

    def close(self) -> None:
        self.env.close()


class _ArmEnvCase:
    """One ``ArmEnv``, reset as its trials end: env steps per call.  ``made``: built by
    ``gymnasium.make``, in the wrappers it adds."""

    def __init__(self, scene: Scene, made: bool = False) -> None:
        import gymnasium

        from armrl.envs import ArmEnv

        self.label = "arm_env_make" if made else "arm_env"
        self.env = gymnasium.make("armrl/TwoLinkReach-v0", scene=scene) if made else ArmEnv(scene)
        self.env.reset(seed=0)
        self.actions = _actions(np.random.default_rng(1), 1, scene.arm.n_joints)[:, 0]
        self.k = 0

    def __call__(self) -> int:
        _, _, terminated, truncated, _ = self.env.step(self.actions[self.k % len(self.actions)])
        self.k += 1
        if terminated or truncated:
            self.env.reset()
        return 1


def cases(scene: Scene, log) -> tuple[list, dict[str, dict]]:
    """The cases of the module docstring, and ``{label: {"skipped": why}}`` for those that
    cannot be built here."""
    import gymnasium

    from armrl.envs import ArmEnv, ArmVectorEnv

    n = scene.arm.n_joints
    vector = ArmVectorEnv(LANES, scene, threads=1)
    out: list = [
        _VectorCase("vector_env_256", vector, n),
        _BatchSimCase(scene, vector.action_scale),
    ]
    sync = gymnasium.vector.SyncVectorEnv([lambda: ArmEnv(scene) for _ in range(LANES)])
    out += [_VectorCase("sync_arm_env_256", sync, n), _ArmEnvCase(scene)]
    out.append(_ArmEnvCase(scene, made=True))
    skipped: dict[str, dict] = {}
    try:
        from armrl.sb3 import ArmVecEnv

        out.append(_VectorCase("sb3_vec_env_256", ArmVecEnv(LANES, scene, threads=1), n, sb3=True))
    except ImportError as exc:
        skipped["sb3_vec_env_256"] = {"skipped": f"ImportError: {exc}"}
    try:
        reacher = gymnasium.make_vec("Reacher-v5", num_envs=8, vectorization_mode="sync")
        out.append(_VectorCase("reacher_sync_8", reacher, reacher.single_action_space.shape[0]))
    except Exception as exc:  # gymnasium[mujoco] missing
        skipped["reacher_sync_8"] = {"skipped": f"{type(exc).__name__}: {exc}"}
    out.append(_VectorCase("vector_env_256_all", ArmVectorEnv(LANES, scene, threads=0), n))
    try:
        out.append(_EnvPoolCase("envpool_reacher_256", 1))
        out.append(_EnvPoolCase("envpool_reacher_256_all", cores()))
    except Exception as exc:  # envpool is optional
        for label in ("envpool_reacher_256", "envpool_reacher_256_all"):
            skipped[label] = {"skipped": f"{type(exc).__name__}: {exc}"}
    for label, why in skipped.items():
        log(f"{label}: skipped ({why['skipped']})")
    return out, skipped


def result(measured: list, best: dict[str, float], skipped: dict, reacher: float | None):
    """The ``interface`` part of the bench's JSON: ``rates`` (env or arm steps/s, summed
    over lanes; ``skipped`` entries), ``ratios`` of every pair of :data:`TARGETS` and the
    ``targets`` with their verdicts (``None`` where a side was skipped)."""
    rates: dict[str, dict] = {c.label: {"rate": best[c.label]} for c in measured}
    rates.update(skipped)
    known = {k: v["rate"] for k, v in rates.items() if "rate" in v}
    if reacher:
        known["reacher"] = reacher
    rows = []
    for name, top, bottom, minimum in TARGETS:
        ratio = known[top] / known[bottom] if top in known and bottom in known else None
        met = None if ratio is None else bool(ratio >= minimum)
        row = {"name": name, "key": top, "peer": bottom, "ratio": ratio, "minimum": minimum}
        rows.append({**row, "met": met})
    vector, every = known.get("vector_env_256"), known.get("vector_env_256_all")
    ratios = {k: vector / v for k, v in known.items() if vector and not k.startswith("vector")}
    peer = known.get("envpool_reacher_256_all")
    all_cores = {"envpool_reacher_256_all": every / peer if every and peer else None}
    return {
        "lanes": LANES,
        "cores": cores(),
        "rates": rates,
        "vector_env_over": ratios,
        "all_cores_over": all_cores,
        "targets": rows,
    }


def format_lines(interface: dict) -> list[str]:
    """The table's section of the Gymnasium interface."""
    lines = [
        "",
        f"Gymnasium interface (env steps/s summed over lanes; {interface['lanes']} lanes)",
        f"{'measurement':34s}{'rate /s':>13s}{'vector env /':>14s}",
    ]
    over = interface["vector_env_over"]
    for label, row in interface["rates"].items():
        if "skipped" in row:
            lines.append(f"  {label:32s} skipped ({row['skipped']})")
            continue
        ratio = f"{over[label]:13.2f}x" if label in over else f"{'-':>14s}"
        lines.append(f"  {label:32s}{row['rate']:13,.0f}{ratio}")
    every = interface["all_cores_over"]["envpool_reacher_256_all"]
    if every is not None:
        lines.append(
            f"  on {interface['cores']} cores: vector env / EnvPool Reacher-v5 {every:.2f}x"
        )
    return lines
