"""The parser of every ``armrl`` subcommand.

Each option has a bounded type from :mod:`armrl.cli.options` or a fixed set of choices,
and a help text that states its default (:class:`~armrl.cli.options.DefaultsFormatter`
appends it where the text does not say it).  The options of ``armrl train`` that are
fields of :class:`armrl.train.presets.TrainConfig` take their help from the field's
documentation and are range-checked by the configuration, like a TOML file's keys.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import NoReturn

from armrl.cli import commands
from armrl.cli.options import (
    PORT,
    POSITIVE,
    SEED,
    DefaultsFormatter,
    directory,
    integer,
    integer_list,
    number,
)
from armrl.model.urdfcheck import MAX_MASS, MAX_OFFSET
from armrl.tools.links import ARMS, budget_help

EXIT_STATUS = (
    "exit status: 0 when the work is done; 2 for bad input (a usage error, a bad "
    "configuration, scene or URDF, an output path that cannot be written), named in one line "
    "on standard error; 1 when the work itself failed (a figure out of tolerance, a file "
    "system that refused, training that diverged); 130 and 143 after SIGINT and SIGTERM; 141 "
    "when standard output was closed (| head), after which armrl train --resume goes on"
)
HOST_HELP = "address the viewer listens on (127.0.0.1: this machine only)"
SCENE_HELP = "scene file or packaged scene name (default: the packaged paper scene)"
URDF_HELP = "URDF file or packaged arm name, instead of the scene's arm (default: the scene's)"
PACKAGE_DIR_HELP = (
    "folder that holds (or is) the package NAME of the URDF's package://NAME/... mesh URIs, "
    "searched before the scene's package_dirs (repeatable; default: none; ROS_PACKAGE_PATH "
    "and installed description packages are searched too)"
)


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on standard error, exit status 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE (PROG --help: usage)`` and exit with status 2."""
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help: usage)\n")


def _parser(sub, name: str, help: str, **kwargs) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, formatter_class=DefaultsFormatter, **kwargs)


def _package_dir(p: argparse.ArgumentParser) -> None:
    """``--package-dir DIR``, repeatable, on every subcommand that loads a URDF."""
    p.add_argument(
        "--package-dir", action="append", type=directory, metavar="DIR", help=PACKAGE_DIR_HELP
    )


def _train(sub) -> None:
    from armrl.train.presets import EXPERIMENTS, TrainConfig
    from armrl.train.session import CONFIG_OPTIONS

    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    p = _parser(sub, "train", "train one of the four experiments")
    p.add_argument(
        "experiment",
        choices=EXPERIMENTS,
        nargs="?",
        help="the experiment (Table 1); required unless --resume",
    )
    p.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue a run from its last checkpoint, with its own config.toml (only "
        "--cycles and --steps, to train on past the planned budget, and --threads may "
        "change); default: a new run",
    )
    for name in CONFIG_OPTIONS:
        doc, default = fields[name].metadata["doc"], fields[name].default
        p.add_argument(f"--{name}", type=integer(), help=f"{doc}; default {default}, or --config's")
    p.add_argument("--scene", help=SCENE_HELP)
    p.add_argument("--urdf", help=URDF_HELP)
    _package_dir(p)
    p.add_argument("--config", help="TOML file of overrides of the preset (default: none)")
    p.add_argument(
        "--table1",
        action="store_true",
        help="Table 1's alpha, beta, sigma_start and actions, without armrl's deviations",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override one key, e.g. --set agent.beta=0.0005 (repeatable; default: none)",
    )
    p.add_argument("--out", help="run directory (default runs/EXPERIMENT-TIMESTAMP)")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an existing run directory (one that holds only armrl's run files)",
    )
    p.add_argument("--view", action="store_true", help="watch lane 0 learn in the browser")
    p.add_argument("--host", default="127.0.0.1", help=HOST_HELP)
    p.set_defaults(func=commands.cmd_train)


def _reproduce(sub) -> None:
    p = _parser(sub, "reproduce", "the four experiments, Table 2 and Figures 2-4")
    p.add_argument("--out", default="reproduction", help="output directory")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an earlier reproduction in --out (one that holds only its files)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep an earlier reproduction in --out and take the runs it finished with the "
        "same configuration and budget; train the others",
    )
    p.add_argument(
        "--budget",
        choices=("quick", "paper"),
        default="quick",
        help="quick: 4 cycles; paper: each experiment until its best level (10 to 60 cycles); "
        "with --links, per arm as --links says",
    )
    p.add_argument(
        "--cycles",
        type=POSITIVE,
        help="exactly this many cycles, on every arm of --links too (default: the budget's rule)",
    )
    p.add_argument("--seeds", type=POSITIVE, help="learners per experiment (default 4)")
    p.add_argument("--trials", type=POSITIVE, default=5000, help="trials per cycle")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scene", help=SCENE_HELP)
    where.add_argument(
        "--links",
        type=integer_list(tuple(ARMS)),
        metavar="N,N,...",
        help="reproduce on these arms instead, by their number of links, each on its packaged "
        "scene, into OUT/N-link, and compare them in OUT/links.md, links.csv and "
        f"links_learning.png; cycles per experiment: {budget_help()} (default: without "
        "--links, the paper's arm alone into OUT)",
    )
    p.add_argument(
        "--planner-starts",
        type=integer(1, 100_000),
        metavar="S",
        help="with --links: starts of the planner-guided reference of each arm, the first of "
        "lane 0's greedy evaluation (default 1000)",
    )
    _package_dir(p)
    p.add_argument(
        "--experiments",
        help="comma-separated subset, e.g. ahc-pos,ahc-tor (default: all four)",
    )
    p.add_argument(
        "--table1",
        action="store_true",
        help="Table 1's alpha, beta, sigma_start and actions (ablates armrl's deviations)",
    )
    p.set_defaults(func=commands.cmd_reproduce)


def _saved_runs(sub) -> None:
    p = _parser(sub, "view", "replay a saved run's greedy policy in the browser")
    p.add_argument("run", help="a run directory of armrl train or armrl baseline")
    p.add_argument("--trials", type=POSITIVE, default=5, metavar="K", help="trials to replay")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random starts")
    p.add_argument(
        "--html", metavar="FILE", help="write a self-contained page and exit (default: serve)"
    )
    p.add_argument("--host", default="127.0.0.1", help=HOST_HELP)
    p.add_argument("--port", type=PORT, help="web server port (default: first free from 7000)")
    p.add_argument("--open", action="store_true", help="open the page in a web browser")
    p.set_defaults(func=commands.cmd_view)

    p = _parser(sub, "evaluate", "run saved agents with and without exploration")
    p.add_argument("run", help="a run directory of armrl train or armrl baseline")
    p.add_argument("--trials", type=POSITIVE, default=1000, help="trials per agent")
    p.add_argument("--seed", type=SEED, default=12345, help="seed of the random starts")
    p.set_defaults(func=commands.cmd_evaluate)


def _baseline(sub) -> None:
    from armrl.tools.baseline import ALGORITHMS, HYPERPARAMETERS

    p = _parser(
        sub,
        "baseline",
        "train Stable-Baselines3's SAC, PPO or TD3 on the task",
        description="Train an SB3 algorithm on armrl.sb3.make_vec_env and write the run "
        "files of armrl train (config.toml, metrics.csv per --trials trials, summary.json), "
        "with each seed's model; needs pip install 'armrl[sb3]'.",
    )
    p.add_argument("algorithm", choices=ALGORITHMS, help="the SB3 algorithm")
    p.add_argument("--control", choices=("torque", "position"), default="torque")
    p.add_argument("--steps", type=POSITIVE, default=300_000, help="env steps per seed")
    p.add_argument(
        "--seeds", type=POSITIVE, default=1, help="models, one after another (see --jobs)"
    )
    p.add_argument("--seed", type=SEED, default=0, help="seed of the first model")
    p.add_argument(
        "--jobs",
        type=POSITIVE,
        default=1,
        help="seeds trained at once, each in its own process (a core each, with --threads 1); "
        "a seed trains the same either way",
    )
    p.add_argument("--lanes", type=POSITIVE, default=8, help="lanes of each model's VecEnv")
    p.add_argument("--trials", type=POSITIVE, default=5000, help="trials per metrics.csv row")
    p.add_argument(
        "--hyperparameters",
        choices=tuple(HYPERPARAMETERS),
        default="default",
        help="SB3's defaults, or RL-Zoo's settings",
    )
    p.add_argument(
        "--sb3",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an SB3 keyword argument over the --hyperparameters set, its value in TOML "
        "(repeatable): --sb3 gamma=0.98 --sb3 'policy_kwargs={net_arch=[64, 64]}'",
    )
    p.add_argument(
        "--normalize",
        action="store_true",
        help="SB3's VecNormalize over the VecEnv (observations and rewards), as RL-Zoo's "
        "Reacher settings",
    )
    p.add_argument("--threads", type=POSITIVE, default=1, help="torch threads, and the VecEnv's")
    p.add_argument(
        "--max-torque",
        type=float,
        help="Nm of a torque action of 1 (default: the scene's env.max_torque, else the arm's)",
    )
    p.add_argument("--scene", help="scene file or packaged scene name (default: paper)")
    p.add_argument("--out", help="run directory (default runs/ALGORITHM-CONTROL-TIMESTAMP)")
    p.add_argument("--force", action="store_true", help="replace a run in --out")
    p.set_defaults(func=commands.cmd_baseline)

    p = _parser(
        sub,
        "merge",
        "merge baseline runs of one setting and different seeds into one run",
        description="Merge runs of armrl baseline that differ only in their seeds (--seed, "
        "--seeds), trained apart, into the run they make up: its config.toml, metrics.csv "
        "(the rows in order of seed), summary.json and models, as if its seeds had been "
        "trained one after another.",
    )
    p.add_argument("runs", nargs="+", help="run directories of armrl baseline")
    p.add_argument("--out", required=True, help="the merged run's directory (required)")
    p.add_argument("--force", action="store_true", help="replace a run in --out")
    p.set_defaults(func=commands.cmd_merge)

    p = _parser(
        sub,
        "compare",
        "runs of armrl train and armrl baseline side by side",
        description="Write compare.md (the last row, rates, greedy evaluation) and "
        "compare.png (successes against env steps and wall time) for the runs given.",
    )
    p.add_argument("runs", nargs="+", help="run directories of armrl train or armrl baseline")
    p.add_argument("--out", required=True, help="folder for compare.md and compare.png (required)")
    p.add_argument(
        "--greedy-trials",
        type=integer(0),
        default=1000,
        help="greedy evaluation trials per seed (0: none; baselines need their models)",
    )
    p.add_argument("--title", default="", help="the figure's title")
    p.set_defaults(func=commands.cmd_compare)


def _crosscheck(sub) -> None:
    from armrl.tools.crosscheck import Tolerances

    tol = Tolerances()
    p = _parser(
        sub,
        "crosscheck",
        "cross-check the simulator against PyBullet and MuJoCo",
        description="Run the same random states, torques and PD commands through "
        "armrl and PyBullet (and MuJoCo if installed), and the same random "
        "configurations through armrl's and PyBullet's collision checks; exit 1 "
        "when a figure exceeds its tolerance.",
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument(
        "--urdf",
        help="an arm alone, with random obstacles for the collision part (default: --scene's)",
    )
    source.add_argument("--scene", help=SCENE_HELP)
    _package_dir(p)
    p.add_argument(
        "--trajectories",
        type=integer(1, 4096),
        default=8,
        metavar="K",
        help="random start states, run as K lanes",
    )
    p.add_argument(
        "--seconds",
        type=number(0.0, above=True, high=3600.0),
        default=1.0,
        metavar="T",
        help="duration of each trajectory",
    )
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random states")
    p.add_argument(
        "--configurations",
        type=integer(1, 10**6),
        default=300,
        metavar="N",
        help="random configurations of the collision part",
    )
    p.add_argument(
        "--band",
        type=number(0.0),
        default=1e-3,
        metavar="M",
        help="skip configurations this close (m) to contact",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--no-mujoco", action="store_true", help="skip MuJoCo even if installed")
    for flag, name, kind, what in (
        ("--accel-tol", "acceleration", number(0.0), "relative acceleration error"),
        ("--trajectory-tol", "trajectory", number(0.0), "|q| and |dq| divergence"),
        (
            "--horizon",
            "horizon",
            number(0.0, above=True),
            "seconds the trajectory tolerance covers",
        ),
        ("--collision-tol", "collisions", integer(0), "contact disagreements"),
        ("--distance-tol", "distance", number(0.0), "distance error of separated pairs in m"),
    ):
        default = getattr(tol, name)
        p.add_argument(flag, type=kind, default=default, help=f"{what} (default {default:g})")
    p.add_argument(
        "--perturb-mass",
        type=number(0.0, above=True),
        default=1.0,
        metavar="SCALE",
        help="test of the check itself: scale PyBullet's link masses",
    )
    p.add_argument(
        "--perturb-obstacles",
        type=number(),
        default=0.0,
        metavar="SHIFT",
        help="test of the check itself: shift PyBullet's obstacles along x (m)",
    )
    p.set_defaults(func=commands.cmd_crosscheck)


def _basics(sub) -> None:
    p = _parser(sub, "info", "describe an arm and its scene")
    p.add_argument("--scene", help=SCENE_HELP)
    p.add_argument("--urdf", help=URDF_HELP)
    _package_dir(p)
    p.set_defaults(func=commands.cmd_info)

    p = _parser(sub, "urdf", "write planar-arm URDFs")
    urdf_sub = p.add_subparsers(dest="urdf_command", required=True, metavar="SUBCOMMAND")
    m = _parser(urdf_sub, "make", "write an n-link planar arm (solid-cylinder link inertias)")
    m.add_argument("--links", type=POSITIVE, required=True, help="number of links (required)")
    metres = number(0.0, above=True, high=MAX_OFFSET)
    m.add_argument("--lengths", type=metres, nargs="+", help="metres per link (default 1/n each)")
    m.add_argument(
        "--masses",
        type=number(0.0, above=True, high=MAX_MASS),
        nargs="+",
        help="kg per link (default 0.5 each)",
    )
    m.add_argument("--radius", type=metres, default=0.03, help="link cylinder radius (m)")
    m.add_argument(
        "--effort", type=number(0.0, above=True, high=1e9), default=100.0,
        help="joint effort limit (Nm)",
    )  # fmt: skip
    m.add_argument("--name", default="planar_arm", help="the robot's name in the URDF")
    m.add_argument("-o", "--output", required=True, help="the URDF file to write (required)")
    m.set_defaults(func=commands.cmd_urdf_make)

    p = _parser(sub, "scene", "write scenes")
    scene_sub = p.add_subparsers(dest="scene_command", required=True, metavar="SUBCOMMAND")
    m = _parser(
        scene_sub,
        "make",
        "write a scene fitted to a planar arm: destination, obstacles, time step, trial "
        "length and torque limit, each explained in the file (docs/scene.md)",
    )
    m.add_argument("--urdf", required=True, help="URDF file or packaged arm name (required)")
    m.add_argument(
        "--package-dir",
        action="append",
        type=directory,
        metavar="DIR",
        help="folder that holds (or is) the package NAME of the URDF's package://NAME/... "
        "mesh URIs, written into the scene's package_dirs (repeatable; default: none; "
        "ROS_PACKAGE_PATH and installed description packages are searched too)",
    )
    m.add_argument("--seed", type=SEED, default=0, help="seed of every random draw")
    m.add_argument("-o", "--output", required=True, help="the scene file to write (required)")
    m.set_defaults(func=commands.cmd_scene_make)

    p = _parser(
        sub,
        "demo",
        "run a random policy in the environment",
        description="Uniform random actions in ArmEnv's normalised action space, trials "
        "restarted as they end; prints how the trials ended, in shares.",
    )
    p.add_argument("--scene", help=SCENE_HELP)
    _package_dir(p)
    p.add_argument(
        "--control", choices=("torque", "position"), default="torque", help="control mode"
    )
    p.add_argument("--steps", type=POSITIVE, default=2000, help="control steps to run")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the environment and actions")
    p.add_argument(
        "--max-torque",
        type=float,
        help="Nm of a torque action of 1 (default: the scene's env.max_torque, else the "
        "arm's; inf: the URDF's whole effort range)",
    )
    p.set_defaults(func=commands.cmd_demo)


def _bench(sub) -> None:
    p = _parser(
        sub,
        "bench",
        "simulator and training speed against Reacher-v5 and PyBullet",
        description="Measure, in one run, the simulator alone (1, 32 and 256 arms, both "
        "backends), training (the four experiments, 1 and 32 lanes) and the peers "
        "(Gymnasium's Reacher-v5 on MuJoCo, PyBullet on the same URDF); print the rates, "
        "their ratios, the targets and the memory per agent.",
    )
    p.add_argument("--json", action="store_true", help="print only the JSON, not the table")
    p.add_argument("--quick", action="store_true", help="short measurements (a few seconds)")
    p.set_defaults(func=commands.cmd_bench)


def _sweep(sub) -> None:
    p = _parser(sub, "sweep", "a grid / random sweep over config keys and seeds")
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (see sweeps/example.toml)")
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local processes, or Ray tasks",
    )
    p.add_argument(
        "--address",
        help="Ray cluster address (auto, HOST:6379, ray://...), with --backend ray only (an "
        "error otherwise); default: a new local Ray instance",
    )
    p.add_argument("--out", help="sweep directory (default runs/sweep-STEM)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out")
    p.add_argument(
        "--workers",
        type=POSITIVE,
        help="local processes (default min(points, CPUs)); CPUs of a local Ray instance",
    )
    p.set_defaults(func=commands.cmd_sweep)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand."""
    parser = Parser(
        prog="armrl",
        description="Reinforcement learning of planar-arm obstacle avoidance and control "
        "(Tham and Prager 1993): train, evaluate, view, reproduce and cross-check.",
        epilog=EXIT_STATUS,
        formatter_class=DefaultsFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_basics, _train, _baseline, _reproduce, _saved_runs, _bench, _crosscheck, _sweep):
        add(sub)
    return parser
