"""The four experiments of Table 1: their presets and the run configuration.

:data:`TABLE1` holds the paper's values, :data:`DEVIATIONS` armrl's measured changes to
them (the reasons are in docs/learning.md), :data:`MULTI_LINK` armrl's own preset for
arms of three or more links (chosen automatically, docs/learning.md "More links"), and
:class:`TrainConfig` a whole run.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

from armrl.config import SEED_MAX, field, from_table
from armrl.errors import ConfigError
from armrl.learn.agents import CONFIGS, AgentConfig
from armrl.learn.ahc import AHCConfig
from armrl.learn.qlearning import Q_POS_ACTIONS, Q_TOR_ACTIONS
from armrl.learn.tiles import CMACConfig

EXPERIMENTS = ("ahc-pos", "ahc-tor", "q-pos", "q-tor")

# Table 1 of the paper.  Deviations are applied from ``DEVIATIONS`` below; the measured
# reasons are in docs/learning.md.
TABLE1 = {
    "ahc-pos": {"kind": "ahc", "alpha": 0.1, "beta": 0.005, "sigma_start": 0.1},
    "ahc-tor": {"kind": "ahc", "alpha": 0.1, "beta": 0.5, "sigma_start": 10.0},
    "q-pos": {"kind": "q", "beta": 0.5, "actions": Q_POS_ACTIONS},
    "q-tor": {"kind": "q", "beta": 0.5, "actions": Q_TOR_ACTIONS},
}
DEVIATIONS = {
    # Table 1's beta = 0.005 collapses AHC-POS (successes fall from 10 % to 1 % in six
    # cycles, trials end in time-outs); ten times smaller learns to 98 % in six cycles.
    "ahc-pos": {"beta": 0.0005},
    # Table 1's sigma_start = 10 Nm throws this 0.5 kg-per-link arm into its joint limits in
    # 3.6 steps on average; after 8 cycles it still succeeds in under 1 % of trials.  With
    # 2 Nm it succeeds in 86 % of trials in cycle 6 (mean of 4 seeds).
    "ahc-tor": {"sigma_start": 2.0},
}
# armrl's preset for arms of three or more links (``preset = "multi-link"``), measured over
# 100,000 trials on scenes/three_link.toml and 300,000 on four_link.toml, 4 seeds each
# (docs/learning.md, "More links"): with 8 tilings of the 6-D state the odd displacements
# 1, 3, ..., 11 repeat modulo 8 (the first and fifth dimensions, and the second and sixth,
# are shifted alike); with 16 they are not (multi_link_tilings(n), per arm).  With gamma
# 0.98 (trials last about 30 steps rather than 10 to 15) AHC-TOR reaches 969 greedy
# successes of 1000 on three links against 864 with the two-link preset; AHC-POS's beta of
# 0.001 keeps the two-link preset's step per weight (0.0005 / 8 = 0.001 / 16) and reaches
# 980.5 on four links against 876.5 with 0.0005.
MULTI_LINK = {
    "ahc-pos": {"gamma": 0.98, "beta": 0.001},
    "ahc-tor": {"gamma": 0.98},
    "q-pos": {},
    "q-tor": {},
}
# armrl's preset for shorter greedy paths in position control (``preset = "short-paths"``),
# measured on the paper's arm over its paper budget, 4 seeds (docs/baselines.md): gamma 0.9
# (the goal's discount then outweighs a slow, safe arrival) and, for AHC-POS, 16 tilings
# at the same step per weight as 8 with 0.0005 (beta 0.001).  AHC-POS: 6.81 greedy steps
# per trial at 998.5 successes of 1000, against 9.03 at 998.5 with the paper preset.
SHORT_PATHS = {
    "ahc-pos": {"gamma": 0.9, "beta": 0.001, "tilings": 16},
    "q-pos": {"gamma": 0.9},
}
PRESETS = ("auto", "paper", "multi-link", "short-paths")
CONTROL = {"ahc-pos": "position", "ahc-tor": "torque", "q-pos": "position", "q-tor": "torque"}


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run: experiment, budget, scene and learner."""

    experiment: str = field("ahc-pos", choices=EXPERIMENTS)
    preset: str = field(
        "auto",
        choices=PRESETS,
        doc="the paper's preset (paper) or armrl's for arms of three or more links "
        "(multi-link: more tilings; for AHC gamma 0.98, and beta 0.001 for AHC-POS); "
        "auto picks by the arm's joints, and the run records which; short-paths: armrl's "
        "for shorter greedy trials in position control (gamma 0.9; AHC-POS also 16 tilings, "
        "beta 0.001)",
    )
    control: str = field("position", choices=("position", "torque"))
    cycles: int = field(10, ge=1, doc="training cycles")
    steps: int = field(
        0,
        ge=0,
        doc="env steps a seed: a seed stops after the cycle in which it reaches them, the "
        "run when every seed has or at --cycles (0: no such budget)",
    )
    trials: int = field(5000, ge=1, doc="trials per cycle (the paper's 5000)")
    seeds: int = field(1, ge=1, le=4096, doc="independent learners, one lane each")
    seed: int = field(0, ge=0, le=SEED_MAX, doc="seed of lane 0; lane k uses seed + k")
    threads: int = field(
        0, ge=0, le=64, doc="threads the lanes are split over (0: every core; 1: one)"
    )
    scene: str = field("", doc="scene file (default: the packaged scenes/paper.toml)")
    urdf: str = field("", doc="URDF to use instead of the scene's")
    package_dirs: tuple[str, ...] = field(
        (), doc="folders searched first for the URDF's package:// packages (--package-dir)"
    )
    agent: AgentConfig = field(AHCConfig(), doc="the learner: [agent] kind = 'ahc' or 'q'")

    def __post_init__(self) -> None:
        """The learner and the control mode must be the experiment's (Table 1)."""
        kind, control = TABLE1[self.experiment]["kind"], CONTROL[self.experiment]
        if self.agent.kind != kind:
            raise ConfigError(
                f"agent.kind: experiment {self.experiment} uses {kind!r}, got {self.agent.kind!r}"
            )
        if self.control != control:
            raise ConfigError(
                f"control: experiment {self.experiment} uses {control!r}, got {self.control!r}"
            )


def multi_link_tilings(joints: int) -> int:
    """Tilings of the multi-link preset: the fewest, a power of two, in which the odd
    displacements ``1, 3, ..., 4n - 1`` of the ``2n`` state variables are all distinct
    (8 for two joints, the paper's; 16 for three or four; 32 for five to eight)."""
    tilings = 8
    while tilings < 4 * joints:
        tilings *= 2
    return tilings


@functools.lru_cache(maxsize=64)
def arm_joints(scene: str = "", urdf: str = "", package_dirs: tuple[str, ...] = ()) -> int:
    """Joints of the arm a run would load (the packaged paper scene's two by default)."""
    if not scene and not urdf:
        return 2
    from armrl.model.scene import load_scene  # the arm's URDF, parsed only when asked

    return load_scene(scene or None, urdf=urdf or None, package_dirs=package_dirs).arm.n_joints


def resolve_preset(choice: str, table1: bool, scene: str, urdf: str, package_dirs=()) -> str:
    """``choice`` with ``"auto"`` resolved: ``"multi-link"`` for an arm of three or more
    joints (unless ``table1``: Table 1 exactly), else ``"paper"``."""
    if choice != "auto":
        return choice
    many = not table1 and arm_joints(scene, urdf, tuple(package_dirs)) >= 3
    return "multi-link" if many else "paper"


def preset(experiment: str, table1: bool = False, **overrides) -> TrainConfig:
    """The configuration of one of the four experiments.

    Parameters
    ----------
    experiment
        ``ahc-pos``, ``ahc-tor``, ``q-pos`` or ``q-tor``.
    table1
        Use Table 1's values exactly, without armrl's measured :data:`DEVIATIONS`.
    overrides
        Further :class:`TrainConfig` fields.  ``preset`` (default ``"auto"``) chooses the
        paper's preset or :data:`MULTI_LINK` (resolved by the arm of ``scene`` and
        ``urdf``: :func:`resolve_preset`); the result records the one used.

    Raises
    ------
    ConfigError
        Naming the field, for an override out of its range (``seeds: must be >= 1``).
    """
    if experiment not in EXPERIMENTS:
        raise ConfigError(f"experiment: must be one of {list(EXPERIMENTS)}, got {experiment!r}")
    choice = overrides.pop("preset", "auto")
    if choice not in PRESETS:
        raise ConfigError(f"preset: must be one of {list(PRESETS)}, got {choice!r}")
    scene, urdf = overrides.get("scene", ""), overrides.get("urdf", "")
    choice = resolve_preset(choice, table1, scene, urdf, overrides.get("package_dirs", ()))
    values = dict(TABLE1[experiment])
    if not table1:
        values.update(DEVIATIONS.get(experiment, {}))
    cmac = None
    if choice == "short-paths":
        if experiment not in SHORT_PATHS:
            raise ConfigError(
                f"preset: short-paths is armrl's for the position experiments "
                f"({', '.join(SHORT_PATHS)}), got {experiment!r}"
            )
        values.update(SHORT_PATHS[experiment])
        tilings = values.pop("tilings", None)
        cmac = CMACConfig(tilings=tilings) if tilings else None
    if choice == "multi-link":
        values.update(MULTI_LINK[experiment])
        joints = arm_joints(scene, urdf, tuple(overrides.get("package_dirs", ())))
        cmac = CMACConfig(tilings=multi_link_tilings(joints))
    agent = CONFIGS[values["kind"]](**values, **({"cmac": cmac} if cmac else {}))
    base = TrainConfig(
        experiment=experiment, preset=choice, control=CONTROL[experiment], agent=agent
    )
    # through from_table, so that overrides are range-checked like a TOML file's keys
    return from_table(TrainConfig, dataclasses.asdict(dataclasses.replace(base, **overrides)))


def config_from_table(
    table: dict, experiment: str | None = None, table1: bool = False
) -> TrainConfig:
    """A :class:`TrainConfig` from a TOML table, on top of the experiment's preset (the
    paper's or :data:`MULTI_LINK`, as the table's ``preset`` says; ``auto`` resolved by the
    arm of its ``scene`` and ``urdf``).

    Raises
    ------
    ConfigError
        Naming the key, for every key :func:`armrl.config.from_table` refuses; an
        ``[agent]`` key of the other learner (``agent.temperature`` for an AHC
        experiment) is named as such.
    """
    name = experiment or table.get("experiment", "ahc-pos")
    where = {key: table[key] for key in ("scene", "urdf") if isinstance(table.get(key), str)}
    dirs = table.get("package_dirs", ())
    if isinstance(dirs, (list, tuple)) and all(isinstance(d, str) for d in dirs):
        where["package_dirs"] = tuple(dirs)
    choice = table.get("preset", "auto")
    base = dataclasses.asdict(preset(name, table1=table1, preset=choice, **where))
    table = without_other_learner(table)
    agent = table.get("agent")
    if isinstance(agent, dict) and name in TABLE1:
        kind = TABLE1[name]["kind"]
        if agent.get("kind", kind) != kind:
            raise ConfigError(f"agent.kind: experiment {name} uses {kind!r}, got {agent['kind']!r}")
        own = {f.name for f in dataclasses.fields(CONFIGS[kind])}
        for key in sorted(set(agent) - own):
            for other, cls in CONFIGS.items():
                if key in {f.name for f in dataclasses.fields(cls)}:
                    raise ConfigError(
                        f"agent.{key}: a setting of the {other!r} learner; {name} uses "
                        f"{kind!r}, whose keys are {', '.join(sorted(own))}"
                    )
    merged = _merge(base, table)
    merged["experiment"], merged["preset"] = name, base["preset"]  # "auto" resolved
    return from_table(TrainConfig, merged)


def without_other_learner(table: dict) -> dict:
    """``table`` without the ``[agent]`` keys of the learner it does not use, if it was
    written in the first layout.

    Runs and checkpoints written before each learner had its own config (armrl 0.1.0's
    first layout) recorded every key of both learners in ``[agent]`` (all but the optional
    ``sigma_min`` and ``sigma_max``); such a table loads as it did, as a run directory, a
    checkpoint, a ``--config`` file or a sweep's base.  A table that names only some keys
    of the other learner keeps them, so that :func:`config_from_table` names them.
    """
    agent = table.get("agent")
    if not isinstance(agent, dict) or agent.get("kind") not in CONFIGS:
        return table
    own = {f.name for f in dataclasses.fields(CONFIGS[agent["kind"]])}
    other = {f.name for cls in CONFIGS.values() for f in dataclasses.fields(cls)} - own
    if not other - {"sigma_min", "sigma_max"} <= set(agent):
        return table
    return {**table, "agent": {k: v for k, v in agent.items() if k not in other}}


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
