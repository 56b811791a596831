"""Deep-RL baselines: Stable-Baselines3's SAC, PPO and TD3 on the task (``armrl baseline``).

A baseline run directory holds the files of an ``armrl train`` run, so that
``armrl evaluate`` and the readers of ``metrics.csv`` take it as they take a CMAC run:

``config.toml``
    The :class:`BaselineConfig`.
``metrics.csv``
    One row per seed per 5000 trials (``trials``; :data:`~armrl.train.trainer.METRIC_COLUMNS`,
    then ``env_steps`` and ``wall_seconds``: where training stood when the row's last trial
    ended), written as the rows come.  ``v_start`` is the critic's value (PPO's ``V``, SAC's
    and TD3's ``min Q(s, pi(s))``) of the starts of the trials that began during the row,
    taken by the model as it is when the row ends; a CMAC run's is its critic at each start
    as the trial begins.
``summary.json``
    Each finished seed's last block, the keyword arguments armrl gave SB3 over its
    defaults (``sb3_kwargs``: the hyperparameter set's, then ``settings``), SB3's and
    torch's versions, wall time and rates; rewritten as each seed ends (``complete`` once
    the last has), so that a run stopped between seeds can be evaluated and compared on
    the seeds it finished (:func:`finished_seeds`).
``model-seed<K>.zip``
    SB3's saved model of each seed (not committed with the docs' runs: weights).
``vecnormalize-seed<K>.pkl``
    With ``normalize``, the running statistics of SB3's ``VecNormalize`` that the model
    learned through (not committed either); ``armrl evaluate`` normalises its observations
    with them.

Each seed trains its own model on :func:`armrl.sb3.make_vec_env` of ``lanes`` lanes; SB3
trains one model per process, so the seeds run one after another.  SB3's settings are per
VecEnv step: with ``lanes`` lanes PPO's rollout is ``lanes * n_steps`` env steps, and SAC
and TD3 take one gradient step per ``lanes`` env steps.  One lane is SB3's own default and
RL-Zoo's for Reacher.  ``normalize`` wraps the VecEnv in SB3's ``VecNormalize``, as RL-Zoo
does for Reacher (``normalize: true``): observations and rewards scaled by running
statistics, its discount the algorithm's ``gamma``; the rows count the env's own rewards.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from armrl.config import SEED_MAX, field, from_table, read_toml, to_table
from armrl.errors import ConfigError
from armrl.sim.events import COLLISION, EVENT_NAMES, JOINT_LIMIT
from armrl.train.checkpoint import atomic_open
from armrl.train.runs import write_metrics
from armrl.train.trainer import METRIC_COLUMNS, evaluation_rng

ALGORITHMS = ("sac", "ppo", "td3")
COLUMNS = (*METRIC_COLUMNS, "env_steps", "wall_seconds")
# RL-Zoo's settings (rl-baselines3-zoo, hyperparams/*.yml): PPO's for Reacher-v4; SAC's and
# TD3's MuJoCo settings (10,000 random steps first, TD3 with Gaussian action noise 0.1)
ZOO: dict[str, dict[str, Any]] = {
    "ppo": {
        "batch_size": 32,
        "n_steps": 512,
        "gamma": 0.9,
        "learning_rate": 0.000104019,
        "ent_coef": 7.52585e-08,
        "clip_range": 0.3,
        "n_epochs": 5,
        "gae_lambda": 1.0,
        "max_grad_norm": 0.9,
        "vf_coef": 0.950368,
    },
    "sac": {"learning_starts": 10000},
    "td3": {"learning_starts": 10000, "action_noise_std": 0.1},
}
HYPERPARAMETERS = {"default": {name: {} for name in ALGORITHMS}, "zoo": ZOO}
# the files of a run's learned state: deleted with the run (--force), never committed
WEIGHTS = ("model-seed*.zip", "vecnormalize-seed*.pkl")


def weight_files(run: Path, removable: bool = False) -> list[Path]:
    """The files of ``run``'s learned state (:data:`WEIGHTS`), or with ``removable`` what
    ``--force`` deletes of it: those and the temporary files their atomic writes left,
    plain files only (never a link, which is refused, nor a folder)."""
    patterns = (*WEIGHTS, *(f"{pattern}.tmp" for pattern in WEIGHTS if removable))
    found = sorted({p for pattern in patterns for p in Path(run).glob(pattern)})
    return [p for p in found if p.is_file() and not (removable and p.is_symlink())]


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """A baseline run: an SB3 algorithm on the task, trained for ``steps`` env steps."""

    algorithm: str = field("sac", choices=ALGORITHMS, doc="the SB3 algorithm")
    control: str = field("torque", choices=("torque", "position"))
    hyperparameters: str = field(
        "default",
        choices=tuple(HYPERPARAMETERS),
        doc="SB3's defaults, or RL-Zoo's settings (PPO's for Reacher; SAC's and TD3's for MuJoCo)",
    )
    steps: int = field(300_000, ge=1, doc="env steps per seed")
    seeds: int = field(1, ge=1, le=64, doc="models, trained one after another")
    seed: int = field(0, ge=0, le=SEED_MAX, doc="seed of the first model; model k uses seed + k")
    lanes: int = field(8, ge=1, le=4096, doc="lanes of each model's VecEnv")
    trials: int = field(5000, ge=1, doc="trials per metrics.csv row")
    threads: int = field(1, ge=1, le=64, doc="torch threads, and the VecEnv's")
    scene: str = field("", doc="scene file (default: the packaged scenes/paper.toml)")
    max_torque: float | None = field(
        None, gt=0.0, doc="Nm of a torque action of 1 (default the scene's; written resolved)"
    )
    settings: tuple[str, ...] = field(
        (), doc="SB3 keyword arguments over the hyperparameter set: KEY=VALUE, a TOML value"
    )
    normalize: bool = field(
        False, doc="SB3's VecNormalize over the VecEnv (observations and rewards), as RL-Zoo"
    )

    def __post_init__(self) -> None:
        for text in self.settings:
            parse_setting(text)

    @property
    def experiment(self) -> str:
        """``sac-tor``, ``ppo-pos``, ...: the name in ``metrics.csv``."""
        return f"{self.algorithm}-{'tor' if self.control == 'torque' else 'pos'}"

    @property
    def label(self) -> str:
        """The experiment, with the hyperparameters where they are not SB3's defaults:
        ``ppo-pos``, ``ppo-pos (zoo, learning_rate=0.0003)``, ``ppo-pos (zoo, normalize)``."""
        if self.hyperparameters == "default" and not self.settings and not self.normalize:
            return self.experiment
        parts = (self.hyperparameters, *self.settings, *(("normalize",) if self.normalize else ()))
        return f"{self.experiment} ({', '.join(parts)})"


def parse_setting(text: str) -> tuple[str, Any]:
    """``("gamma", 0.98)`` of ``"gamma=0.98"``: a keyword argument of the SB3 algorithm and
    its value in TOML (``net_arch=[64, 64]``, ``policy_kwargs={net_arch=[64, 64]}``).

    Raises
    ------
    armrl.ConfigError
        Naming ``settings`` and the text, if it is not ``KEY=VALUE`` with a TOML value.
    """
    key, sep, value = text.partition("=")
    key = key.strip()
    try:
        if not (sep and key.isidentifier()):
            raise ValueError("no KEY=")
        return key, tomllib.loads(f"value = {value}")["value"]
    except (ValueError, tomllib.TOMLDecodeError):
        raise ConfigError(
            f"settings: {text!r}: expected KEY=VALUE with a TOML value "
            "(gamma=0.98, n_steps=1024, policy_kwargs={net_arch=[64, 64]})"
        ) from None


def import_sb3():
    """The ``stable_baselines3`` module.

    Raises
    ------
    armrl.ConfigError
        Saying how to install it, if it is missing.
    """
    try:
        import armrl.sb3  # noqa: F401 - its ImportError says how to install the extra
    except ImportError as exc:
        raise ConfigError(f"SB3 baselines: {exc}") from None
    import stable_baselines3  # armrl.sb3 imported it

    return stable_baselines3


def is_baseline(run: Path) -> bool:
    """Whether ``run``'s ``config.toml`` is a baseline's (it names an ``algorithm``)."""
    path = Path(run) / "config.toml"
    return path.is_file() and "algorithm" in read_toml(path)


def read_baseline(run: Path) -> BaselineConfig:
    """The :class:`BaselineConfig` of a baseline run directory."""
    path = Path(run) / "config.toml"
    try:
        return from_table(BaselineConfig, read_toml(path))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def sb3_kwargs(config: BaselineConfig) -> dict[str, Any]:
    """The keyword arguments of the SB3 algorithm (beyond policy, env and seed): the
    hyperparameter set's, then ``settings`` over them.

    Raises
    ------
    armrl.ConfigError
        For a setting that is not an argument of the algorithm, naming it.
    """
    kwargs = dict(HYPERPARAMETERS[config.hyperparameters][config.algorithm])
    cls = getattr(import_sb3(), config.algorithm.upper())
    known = set(inspect.signature(cls).parameters) - {"policy", "env", "seed"}
    for text in config.settings:
        key, value = parse_setting(text)
        if key not in known | {"action_noise_std"}:
            raise ConfigError(
                f"settings: {key!r} is not an argument of SB3's {cls.__name__} "
                f"(nor action_noise_std); it takes {', '.join(sorted(known))}"
            )
        kwargs[key] = value
    std = kwargs.pop("action_noise_std", None)
    if std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        n = scene_of(config).arm.n_joints
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), np.full(n, std))
    return kwargs


def vec_env(config: BaselineConfig, lanes: int, seed: int, kwargs: dict[str, Any]):
    """The VecEnv a model of ``config`` learns on: :func:`armrl.sb3.make_vec_env`, in SB3's
    ``VecNormalize`` with ``normalize`` (its discount ``kwargs``' ``gamma``, else the
    algorithm's default)."""
    from armrl.sb3 import make_vec_env

    env = make_vec_env(lanes, seed=seed, scene=config.scene or None, control=config.control,
                       max_torque=config.max_torque, threads=config.threads)  # fmt: skip
    if not config.normalize:
        return env
    from stable_baselines3.common.vec_env import VecNormalize

    cls = getattr(import_sb3(), config.algorithm.upper())
    gamma = kwargs.get("gamma", inspect.signature(cls).parameters["gamma"].default)
    return VecNormalize(env, gamma=gamma)


def scene_of(config: BaselineConfig):
    """The scene a baseline run of ``config`` trains on (its ``scene``, else the paper's)."""
    from armrl.model.scene import load_scene

    return load_scene(config.scene or None)


class Tally:
    """Counts the trials that end in a VecEnv step into rows of ``trials`` trials.

    :meth:`add` takes a step's ``dones``, rewards and infos; a row is complete when its
    ``trials`` trials have ended (lanes in order, so a step that ends more trials than
    the row needs starts the next row with the rest).
    """

    def __init__(self, config: BaselineConfig, seed: int, started: float, on_row=None) -> None:
        self.config, self.seed, self.started, self.on_row = config, seed, started, on_row
        self.rows: list[dict[str, Any]] = []
        self.starts: list[np.ndarray] = []
        self._new()

    def _new(self) -> None:
        self.counts = dict.fromkeys(EVENT_NAMES[1:], 0)
        self.steps, self.hits, self.hit_reward = 0, 0, 0.0

    def add(self, dones, rewards, infos, env_steps: int, obs: np.ndarray, values) -> None:
        """Count the trials ended in one step; ``values(obs)`` gives the critic's value of
        the new starts, summed into the row's ``v_start``."""
        for lane in np.flatnonzero(dones):
            info = infos[lane]
            self.counts[info["event"]] += 1
            self.steps += int(info["steps"])
            if info["event"] in (EVENT_NAMES[COLLISION], EVENT_NAMES[JOINT_LIMIT]):
                self.hits += 1
                self.hit_reward += float(rewards[lane])
            self.starts.append(obs[lane])
            if sum(self.counts.values()) == self.config.trials:
                self._row(env_steps, values)

    def _row(self, env_steps: int, values) -> None:
        c, trials = self.counts, self.config.trials
        self.rows.append(
            {
                "experiment": self.config.experiment,
                "seed": self.seed,
                "cycle": len(self.rows) + 1,
                "trials": trials,
                "successes": c["goal"],
                "collisions": c["collision"],
                "joint_limits": c["joint_limit"],
                "timeouts": c["timeout"],
                "steps": self.steps,
                "mean_steps": self.steps / trials,
                "blowups": c["blowup"],
                "collision_reward": self.hit_reward / max(self.hits, 1),
                "v_start": float(np.mean(values(np.array(self.starts)))),
                "env_steps": env_steps,
                "wall_seconds": round(time.perf_counter() - self.started, 3),
            }
        )
        self.starts = []
        self._new()
        if self.on_row is not None:
            self.on_row(self.rows)


def start_values(model, obs: np.ndarray) -> np.ndarray:
    """The model's critic at the observations: PPO's ``V(s)``, SAC's and TD3's
    ``min Q(s, pi(s))`` with the deterministic action."""
    import torch

    with torch.no_grad():
        x = model.policy.obs_to_tensor(obs)[0]
        if hasattr(model.policy, "predict_values"):
            return model.policy.predict_values(x).cpu().numpy().ravel()
        sac = model.__class__.__name__ == "SAC"
        action = model.policy.actor(x, deterministic=True) if sac else model.policy.actor(x)
        q = torch.min(torch.cat(model.policy.critic(x, action), dim=1), dim=1).values
        return q.cpu().numpy()


def _callback(tally: Tally, model_values):
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            env_steps = self.num_timesteps
            loc = self.locals
            rewards = loc["rewards"]
            if isinstance(self.training_env, VecNormalize):  # the env's rewards, not scaled
                rewards = self.training_env.get_original_reward()
            tally.add(loc["dones"], rewards, loc["infos"], env_steps, loc["new_obs"],
                      model_values)  # fmt: skip
            return True

    return Count()


def finished_seeds(run: Path) -> list[int]:
    """The seeds of a baseline run that finished training (its ``summary.json``'s), in
    order: every seed of a complete run, none of a run stopped in its first seed."""
    path = Path(run) / "summary.json"
    if not path.is_file():
        return []
    return sorted(int(seed) for seed in json.loads(path.read_text())["seeds"])


def resolved(config: BaselineConfig) -> BaselineConfig:
    """``config`` with the ``max_torque`` of its scene written in, in torque control, so
    that its run's evaluation uses the torques it trained with."""
    if config.control != "torque" or config.max_torque is not None:
        return config
    from armrl.envs.spaces import action_scale

    torque = float(action_scale(scene_of(config), "torque").max())
    return dataclasses.replace(config, max_torque=torque)


def train_baseline(out: Path, config: BaselineConfig, log=print) -> dict:
    """Train the baseline run ``out`` (created; its files are written as they come, the
    summary as each seed ends) and return its summary.  ``log`` hears a line per seed."""
    sb3 = import_sb3()
    import torch
    from stable_baselines3.common.logger import Logger

    torch.set_num_threads(config.threads)
    config = resolved(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "config.toml", "w") as fh:
        fh.write(tomli_w.dumps(to_table(config)))
    cls = getattr(sb3, config.algorithm.upper())
    rows: list[dict] = []
    seeds: dict[str, Any] = {}
    total = time.perf_counter()
    for k in range(config.seeds):
        seed = config.seed + k
        kwargs = sb3_kwargs(config)
        env = vec_env(config, config.lanes, seed, kwargs)
        model = cls("MlpPolicy", env, seed=seed, verbose=0, **kwargs)
        # SB3's own logger, even silent, makes an empty folder in the temp dir per learn()
        model.set_logger(Logger(folder=None, output_formats=[]))
        started = time.perf_counter()
        # metrics.csv grows row by row: the seeds before, then this one's rows so far
        write = functools.partial(lambda done, mine: _write_metrics(out, done + mine), list(rows))
        tally = Tally(config, seed, started, on_row=write)
        model.learn(config.steps, callback=_callback(tally, functools.partial(start_values, model)))
        wall = time.perf_counter() - started
        steps = int(model.num_timesteps)  # PPO ends on whole rollouts: maybe past config.steps
        model.save(out / f"model-seed{seed}.zip")
        if config.normalize:
            env.save(out / f"vecnormalize-seed{seed}.pkl")
        rows += tally.rows
        _write_metrics(out, rows)
        last = tally.rows[-1] if tally.rows else {}
        seeds[str(seed)] = {
            "final": {key: last.get(key) for key in ("successes", "mean_steps", "collisions",
                                                     "joint_limits", "timeouts", "blowups")},
            "wall_seconds": round(wall, 3),
            "env_steps": steps,
            "env_steps_per_second": round(steps / wall, 1),
            "trials": sum(r["trials"] for r in tally.rows),
        }  # fmt: skip
        summary = {
            "experiment": config.experiment,
            "algorithm": config.algorithm,
            "sb3_version": sb3.__version__,
            "torch_version": torch.__version__,
            "hyperparameters": config.hyperparameters,
            "sb3_kwargs": {key: repr(value) for key, value in kwargs.items()},
            "seeds": seeds,
            "complete": k + 1 == config.seeds,
            "wall_seconds": round(time.perf_counter() - total, 3),
            "config": dataclasses.asdict(config),
        }
        write_summary(out, summary)
        log(f"seed {seed}: {len(tally.rows)} rows of {config.trials} trials, last "
            f"{last.get('successes')} successes, {wall:.0f} s "
            f"({steps / wall:.0f} env steps/s)")  # fmt: skip
    return summary


def _write_metrics(out: Path, rows: list[dict]) -> None:
    write_metrics(out, rows, COLUMNS)


def write_summary(out: Path, summary: dict) -> None:
    """Write a baseline run's ``summary.json`` atomically."""
    with atomic_open(Path(out) / "summary.json", "w") as fh:
        fh.write(json.dumps(summary, indent=2))


def evaluate_baseline(
    run: Path, trials: int, greedy: bool, seed: int = 12345
) -> dict[str, np.ndarray]:
    """Each seed's saved model for ``trials`` trials without learning: per-seed arrays
    ``successes``, ``collisions``, ``joint_limits``, ``timeouts``, ``blowups``, ``steps``
    and ``mean_steps``, as :func:`armrl.train.trainer.evaluate` gives them for a CMAC run,
    over the seeds that finished training (:func:`finished_seeds`).
    ``greedy`` takes the policy's deterministic action (TD3's policy is deterministic
    either way).

    Model ``k`` (the run's ``k``-th seed) runs its trials one after another in an
    :class:`~armrl.envs.ArmEnv` whose starts come from
    :func:`~armrl.train.trainer.evaluation_rng` ``(seed, k)``: the starts, in order, that
    seed ``k`` of a CMAC run meets in ``armrl evaluate`` with the same ``seed``.  Without
    ``greedy`` the policy's own draws come from torch, seeded by SB3's
    ``set_random_seed(seed + k)`` before model ``k``'s trials, so that the evaluation is
    reproducible too.  A ``normalize`` run's model sees its observations normalised by the
    statistics saved with it (``vecnormalize-seed<K>.pkl``), frozen.
    """
    seeds = _models(run)
    keys = ("successes", "collisions", "joint_limits", "timeouts", "blowups", "steps")
    result = {key: np.zeros(len(seeds)) for key in keys}
    names = dict(zip(EVENT_NAMES[1:], ("successes", "collisions", "joint_limits",
                                       "timeouts", "blowups"), strict=True))  # fmt: skip
    for i, model_seed in enumerate(seeds):
        for info, _ in _trials(run, model_seed, trials, greedy, seed):
            result[names[info["event"]]][i] += 1
            result["steps"][i] += info["steps"]
    result["mean_steps"] = result["steps"] / trials
    return result


def baseline_trials(
    run: Path, trials: int, seed: int = 0
) -> tuple[int, list[tuple[np.ndarray, str]]]:
    """The greedy trials of a baseline run's first finished seed, recorded for a replay
    (``armrl view``): that seed and, per trial, its joint angles ``(T + 1, n)`` from the
    start and its event.  They are that model's trials in :func:`evaluate_baseline` with
    the same ``seed``: for a run whose first seed is ``config.seed``, the starts a CMAC
    run's lane 0 replays in ``armrl view --seed``."""
    model_seed = _models(run)[0]
    recorded = _trials(run, model_seed, trials, True, seed, record=True)
    return model_seed, [(np.array(path), info["event"]) for info, path in recorded]


def _models(run: Path) -> list[int]:
    """:func:`finished_seeds`, once SB3 imports (:func:`import_sb3`); or the error that
    there is none."""
    import_sb3()
    seeds = finished_seeds(run)
    if not seeds:
        raise ConfigError(f"{run}: no seed finished training (no summary.json)")
    return seeds


def _trials(
    run: Path, model_seed: int, trials: int, greedy: bool, seed: int, record: bool = False
) -> Iterator[tuple[dict, list[np.ndarray] | None]]:
    """Model ``model_seed``'s trials, one by one: each one's last info and, with
    ``record``, its joint angles from the start (else ``None``); as
    :func:`evaluate_baseline` describes them."""
    sb3 = import_sb3()
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from armrl.envs import ArmEnv

    config = read_baseline(run)
    k = model_seed - config.seed
    saved = Path(run) / f"model-seed{model_seed}.zip"
    if not saved.is_file():
        raise ConfigError(f"{saved}: no saved model (the docs' runs are committed without)")
    model = getattr(sb3, config.algorithm.upper()).load(saved, device="cpu")
    observe = None
    if config.normalize:
        stats = Path(run) / f"vecnormalize-seed{model_seed}.pkl"
        if not stats.is_file():
            raise ConfigError(f"{stats}: no saved VecNormalize statistics for {saved.name}")
        observe = VecNormalize.load(str(stats), vec_env(dataclasses.replace(
            config, normalize=False), 1, seed, {}))  # fmt: skip
        observe.training = False
    env = ArmEnv(config.scene or None, config.control, config.max_torque)
    env.np_random = evaluation_rng(seed, k)
    set_random_seed(seed + k)
    for _ in range(trials):
        obs, _ = env.reset()
        path = [env.sim.q[0].copy()] if record else None
        ended = False
        while not ended:
            seen = obs if observe is None else observe.normalize_obs(obs)
            action, _ = model.predict(seen, deterministic=greedy)
            obs, _, terminated, truncated, info = env.step(action)
            ended = terminated or truncated
            if record:
                path.append(env.sim.q[0].copy())
        yield info, path
