"""The ``armrl`` command line.

Commands
--------
``armrl info [--scene FILE] [--urdf FILE]``
    Describe an arm and its scene.
``armrl demo [--scene FILE] [--control torque|position] [--steps N]``
    Run a random policy in the environment and print what happened.
``armrl train EXPERIMENT [options]``
    Train one of ``ahc-pos``, ``ahc-tor``, ``q-pos``, ``q-tor`` (Table 1); ``--view``
    streams lane 0 to a meshcat page in the browser.
``armrl evaluate RUN_DIR [--trials N]``
    Run saved agents with and without exploration.
``armrl view RUN_DIR [--trials K] [--html FILE] [--seed S]``
    Replay lane 0's greedy policy in the browser (meshcat), or write it as a static page.
``armrl crosscheck [--urdf FILE | --scene FILE] [--trajectories K] [--seconds T] [--json]``
    Cross-check the dynamics and collision checks against PyBullet (and MuJoCo).
``armrl bench [--json] [--quick]``
    Simulator and training speed against Reacher-v5 (MuJoCo) and PyBullet, in one run.
``armrl sweep SWEEP.toml [--backend local|ray] [--address ADDR] [--out DIR] [--resume]``
    Run a grid / random sweep over config keys and seeds, on this machine or on Ray.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path

from armrl.errors import ConfigError, SceneError, TrainingError, URDFError


def cmd_train(args: argparse.Namespace) -> int:
    """``armrl train``: a new or resumed run, by :mod:`armrl.train.session`."""
    from armrl.train.session import LiveView, TrainOptions, run_session, start_run
    from armrl.train.trainer import Trainer

    if args.out and not args.resume:
        check_output(args.out, "--out", folder=True)
    names = [f.name for f in dataclasses.fields(TrainOptions)]
    options = TrainOptions(**{name: getattr(args, name) for name in names})
    trainer, out, wall = start_run(options)

    # the viewer is armrl.viz's: the session opens it (and closes it) with its signal handlers on
    def open_view(trainer: Trainer) -> LiveView | None:
        from armrl.viz import train_view

        return train_view(trainer, host=args.view_host)

    return run_session(trainer, out, wall, open_view if args.view else None)


def cmd_view(args: argparse.Namespace) -> int:
    """``armrl view``: replay lane 0's greedy policy in the browser or as a static page."""
    from armrl.train.runs import load_run
    from armrl.viz import Viewer, ViewerError, record_trials

    if args.html:
        check_output(args.html, "--html")
    config, scene, agent = load_run(Path(args.run))
    trials = record_trials(scene, agent, config.control, args.trials, seed=args.seed)
    events = {}
    for trial in trials:
        events[trial.event] = events.get(trial.event, 0) + 1
    print(f"{config.experiment}: lane 0, greedy, {len(trials)} trial(s): {events}")
    try:
        with Viewer(scene, host=args.host, port=args.port) as viewer:
            viewer.animate(trials)
            if args.html:
                print(f"wrote {viewer.write_html(args.html)}")
                return 0
            print(f"viewer: {viewer.url}  (Ctrl-C to stop)", flush=True)
            if args.open:
                viewer.open()
            try:
                while viewer.alive():
                    time.sleep(0.25)
            except KeyboardInterrupt:
                print("stopped", file=sys.stderr)
    except ViewerError as exc:
        print(f"armrl view: error: {exc}", file=sys.stderr)
        return 1
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``armrl evaluate``: saved agents with and without exploration."""
    from armrl.train.runs import load_run
    from armrl.train.trainer import evaluate

    config, scene, agent = load_run(Path(args.run))
    print(f"{config.experiment}: {agent.batch} agent(s), {args.trials} trials each")
    for greedy in (False, True):
        res = evaluate(scene, agent, config.control, args.trials, greedy=greedy, seed=args.seed)
        label = "greedy     " if greedy else "exploring  "
        print(
            f"{label} successes {res['successes'].mean():8.1f}/{args.trials}  "
            f"steps/trial {res['mean_steps'].mean():6.2f}  "
            f"collisions {res['collisions'].mean():7.1f}  "
            f"limits {res['joint_limits'].mean():7.1f}  "
            f"timeouts {res['timeouts'].mean():7.1f}"
        )
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``armrl reproduce``: Table 2 and Figures 2-4 (:mod:`armrl.tools.reproduce`)."""
    from armrl.tools.reproduce import reproduce
    from armrl.train.presets import EXPERIMENTS

    out = check_output(args.out, "--out", folder=True)
    experiments = tuple(args.experiments.split(",")) if args.experiments else EXPERIMENTS
    unknown = sorted(set(experiments) - set(EXPERIMENTS))
    if unknown:
        raise ConfigError(f"--experiments: unknown {unknown}; choose from {list(EXPERIMENTS)}")
    print(f"armrl reproduce: budget {args.budget} -> {out}")
    result = reproduce(
        out,
        budget=args.budget,
        cycles=args.cycles,
        seeds=args.seeds,
        trials=args.trials,
        scene_path=args.scene,
        experiments=experiments,
        table1=args.table1,
    )
    print((out / "table2.md").read_text())
    print(f"wall time {result['wall_seconds']:.1f} s")
    return 0


def cmd_urdf_make(args: argparse.Namespace) -> int:
    """``armrl urdf make``: write a planar-arm URDF (:mod:`armrl.model.urdfgen`)."""
    from armrl.model.arm import load_arm
    from armrl.model.urdfgen import write_planar_arm

    check_output(args.output, "-o")
    n = args.links
    lengths = args.lengths or [1.0 / n] * n
    masses = args.masses or [0.5] * n
    if len(lengths) != n or len(masses) != n:
        raise ConfigError(f"--lengths and --masses need {n} values each (--links {n})")
    try:
        write_planar_arm(
            args.output, lengths, masses, radius=args.radius, effort=args.effort, name=args.name
        )
    except ValueError as exc:
        raise ConfigError(f"armrl urdf make: {exc}") from None
    arm = load_arm(args.output)  # what we write must load
    print(f"wrote {args.output}: {arm.n_joints} links, reach {arm.reach()[1]:.3f} m")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """``armrl info``: describe an arm and its scene."""
    from armrl.model.scene import load_scene

    scene = load_scene(args.scene, urdf=args.urdf)
    arm = scene.arm
    print(f"scene {scene.config.name} ({scene.path})")
    print(f"arm {arm.path}: {arm.n_joints} joints {arm.joint_names}")
    for k, name in enumerate(arm.joint_names):
        print(
            f"  {name}: limits [{arm.lower[k]:+.3f}, {arm.upper[k]:+.3f}] rad, "
            f"effort {arm.effort[k]:g} Nm"
        )
    inner, outer = arm.reach()
    print(
        f"reach {inner:.3f} m to {outer:.3f} m; goal {scene.goal.tolist()} "
        f"(tolerance {scene.config.goal.tolerance} m)"
    )
    for o in scene.obstacles:
        shape = (
            f"radius {o.radius}" if o.kind == "circle" else f"size {list(o.size)} angle {o.angle}"
        )
        print(f"  obstacle {o.name}: {o.kind} at {list(o.center)} {shape}")
    print(
        f"time step {scene.config.sim.dt} s x {scene.config.sim.substeps} substeps = control "
        f"period {scene.control_period:.3f} s; {scene.config.sim.max_steps} steps per trial"
    )
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """``armrl demo``: a random policy in the environment."""
    from armrl.envs.arm_env import ArmEnv

    env = ArmEnv(args.scene, control=args.control)
    obs, info = env.reset(seed=args.seed)
    events: dict = {}
    trials, steps = 0, 0
    started = time.perf_counter()
    while steps < args.steps:
        obs, r, terminated, truncated, info = env.step(env.action_space.sample() * 0.2)
        steps += 1
        if terminated or truncated:
            trials += 1
            events[info["event"]] = events.get(info["event"], 0) + 1
            obs, info = env.reset()
    wall = time.perf_counter() - started
    print(
        f"random policy ({args.control}): {steps} steps, {trials} trials, events {events}, "
        f"{steps / wall:.0f} steps/s"
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``armrl sweep``: a grid or random sweep (:mod:`armrl.tools.sweep`)."""
    from armrl.tools.sweep import cmd_sweep as run

    return run(args)


def cmd_bench(args: argparse.Namespace) -> int:
    """``armrl bench``: speed against the peers (:mod:`armrl.tools.bench`)."""
    from armrl.tools.bench import main_bench

    return main_bench(quick=args.quick, as_json=args.json)


def cmd_crosscheck(args: argparse.Namespace) -> int:
    """``armrl crosscheck``: the physics against PyBullet and MuJoCo."""
    import json

    from armrl.tools.crosscheck import Perturbation, Tolerances, format_report, run_crosscheck

    tolerances = Tolerances(
        acceleration=args.accel_tol,
        trajectory=args.trajectory_tol,
        horizon=args.horizon,
        collisions=args.collision_tol,
        distance=args.distance_tol,
    )
    perturb = Perturbation(mass_scale=args.perturb_mass, obstacle_shift=args.perturb_obstacles)
    try:
        report = run_crosscheck(
            scene=args.scene,
            urdf=args.urdf,
            trajectories=args.trajectories,
            seconds=args.seconds,
            seed=args.seed,
            configurations=args.configurations,
            band=args.band,
            tolerances=tolerances,
            perturb=perturb,
            use_mujoco=not args.no_mujoco,
        )
    except ImportError as exc:
        print(f"armrl crosscheck: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 1 if report["failures"] else 0


def check_output(path: str | os.PathLike, option: str, folder: bool = False) -> Path:
    """``path`` as an output of ``option``, checked before any work is done: a file's
    folder must exist; a folder (``folder``) may be made, below an existing folder; either
    way nothing in the way may be a file, and the folder must be writable.

    Raises
    ------
    ConfigError
        Naming the option, the path and what is wrong with it.
    """
    out = Path(path)
    if folder and out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {out}: exists and is not a directory")
    if not folder and out.is_dir():
        raise ConfigError(f"{option} {out}: is a directory; name a file")
    above = next(p for p in (out.parent, *out.parent.parents) if p.exists() or p == p.parent)
    if not above.is_dir():
        raise ConfigError(f"{option} {out}: {above} is a file, not a directory")
    if not folder and above != out.parent:
        raise ConfigError(f"{option} {out}: the directory {out.parent} does not exist")
    if not os.access(above, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {out}: cannot write in {above}")
    return out


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand."""
    from armrl.train.presets import EXPERIMENTS

    parser = argparse.ArgumentParser(
        prog="armrl", description=__doc__.split("\n")[0].replace("``", "")
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="describe an arm and its scene")
    p.add_argument("--scene")
    p.add_argument("--urdf")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("urdf", help="write planar-arm URDFs")
    urdf_sub = p.add_subparsers(dest="urdf_command", required=True, metavar="SUBCOMMAND")
    m = urdf_sub.add_parser(
        "make",
        help="write an n-link planar arm (solid-cylinder link inertias)",
    )
    m.add_argument("--links", type=_positive(int), required=True, help="number of links")
    m.add_argument("--lengths", type=float, nargs="+", help="metres per link (default 1/n)")
    m.add_argument("--masses", type=float, nargs="+", help="kg per link (default 0.5)")
    m.add_argument("--radius", type=float, default=0.03, help="link cylinder radius (m)")
    m.add_argument("--effort", type=float, default=100.0, help="joint effort limit (Nm)")
    m.add_argument("--name", default="planar_arm")
    m.add_argument("-o", "--output", required=True)
    m.set_defaults(func=cmd_urdf_make)

    p = sub.add_parser("demo", help="run a random policy in the environment")
    p.add_argument("--scene")
    p.add_argument("--control", choices=("torque", "position"), default="torque")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("train", help="train one of the four experiments")
    p.add_argument("experiment", choices=EXPERIMENTS, nargs="?")
    p.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue a run from its last checkpoint, with its own config.toml (only "
        "--cycles may change: train on past the planned number)",
    )
    p.add_argument("--cycles", type=int)
    p.add_argument("--trials", type=int, help="trials per cycle (default 5000)")
    p.add_argument("--seeds", type=int, help="independent learners, trained as lanes")
    p.add_argument("--seed", type=int, help="seed of the first lane")
    p.add_argument("--threads", type=int)
    p.add_argument("--scene")
    p.add_argument("--urdf")
    p.add_argument("--config", help="TOML file with overrides of the experiment's preset")
    p.add_argument(
        "--table1",
        action="store_true",
        help="Table 1's alpha, beta, sigma_start and actions, without armrl's deviations",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override one key, e.g. --set agent.beta=0.0005 (repeatable)",
    )
    p.add_argument("--out", help="run directory (default runs/EXPERIMENT-TIMESTAMP)")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an existing run directory (one that holds only armrl's run files)",
    )
    p.add_argument("--view", action="store_true", help="watch lane 0 learn in the browser")
    p.add_argument("--view-host", default="127.0.0.1", help="address the viewer listens on")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("reproduce", help="the four experiments, Table 2 and Figures 2-4")
    p.add_argument("--out", default="reproduction")
    p.add_argument("--budget", choices=("quick", "paper"), default="quick")
    p.add_argument("--cycles", type=int, help="exactly this many cycles per experiment")
    p.add_argument("--seeds", type=int, help="learners per experiment (default 4)")
    p.add_argument("--trials", type=int, default=5000, help="trials per cycle")
    p.add_argument("--scene")
    p.add_argument("--experiments", help="comma-separated subset, e.g. ahc-pos,ahc-tor")
    p.add_argument(
        "--table1",
        action="store_true",
        help="Table 1's alpha, beta, sigma_start and actions (ablates armrl's deviations)",
    )
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("view", help="replay a saved run's greedy policy in the browser")
    p.add_argument("run")
    p.add_argument("--trials", type=_positive(int), default=5, metavar="K", help="default 5")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    p.add_argument("--html", metavar="FILE", help="write a self-contained page and exit")
    p.add_argument("--host", default="127.0.0.1", help="address the viewer listens on")
    p.add_argument("--port", type=int, help="web server port (default: first free from 7000)")
    p.add_argument("--open", action="store_true", help="open the page in a web browser")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("evaluate", help="run saved agents with and without exploration")
    p.add_argument("run")
    p.add_argument(
        "--trials", type=_positive(int), default=1000, help="trials per agent (default 1000)"
    )
    p.add_argument("--seed", type=int, default=12345)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "bench",
        help="simulator and training speed against Reacher-v5 and PyBullet",
        description="Measure, in one run, the simulator alone (1, 32 and 256 arms, both "
        "backends), training (the four experiments, 1 and 32 lanes) and the peers "
        "(Gymnasium's Reacher-v5 on MuJoCo, PyBullet on the same URDF); print the rates, "
        "their ratios, the targets and the memory per agent.",
    )
    p.add_argument("--json", action="store_true", help="print only the JSON, not the table")
    p.add_argument("--quick", action="store_true", help="short measurements (a few seconds)")
    p.set_defaults(func=cmd_bench)

    from armrl.tools.crosscheck import Tolerances

    tol = Tolerances()
    p = sub.add_parser(
        "crosscheck",
        help="cross-check the simulator against PyBullet and MuJoCo",
        description="Run the same random states, torques and PD commands through "
        "armrl and PyBullet (and MuJoCo if installed), and the same random "
        "configurations through armrl's and PyBullet's collision checks; exit 1 "
        "when a figure exceeds its tolerance.",
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument("--urdf", help="an arm alone (random obstacles for the collision part)")
    source.add_argument("--scene", help="a scene file (default: the packaged paper scene)")
    p.add_argument(
        "--trajectories",
        type=_positive(int),
        default=8,
        metavar="K",
        help="random start states, run as K lanes (default 8)",
    )
    p.add_argument(
        "--seconds",
        type=_positive(float),
        default=1.0,
        metavar="T",
        help="duration of each trajectory (default 1)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--configurations",
        type=_positive(int),
        default=300,
        metavar="N",
        help="random configurations of the collision part (default 300)",
    )
    p.add_argument(
        "--band",
        type=float,
        default=1e-3,
        metavar="M",
        help="skip configurations this close (m) to contact (default 1e-3)",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--no-mujoco", action="store_true", help="skip MuJoCo even if installed")
    for flag, name, kind, what in (
        ("--accel-tol", "acceleration", float, "relative acceleration error"),
        ("--trajectory-tol", "trajectory", float, "|q| and |dq| divergence"),
        ("--horizon", "horizon", _positive(float), "seconds the trajectory tolerance covers"),
        ("--collision-tol", "collisions", int, "contact disagreements"),
        ("--distance-tol", "distance", float, "distance error of separated pairs in m"),
    ):
        default = getattr(tol, name)
        p.add_argument(flag, type=kind, default=default, help=f"{what} (default {default:g})")
    p.add_argument(
        "--perturb-mass",
        type=_positive(float),
        default=1.0,
        metavar="SCALE",
        help="test of the check itself: scale PyBullet's link masses",
    )
    p.add_argument(
        "--perturb-obstacles",
        type=float,
        default=0.0,
        metavar="SHIFT",
        help="test of the check itself: shift PyBullet's obstacles along x (m)",
    )
    p.set_defaults(func=cmd_crosscheck)

    p = sub.add_parser("sweep", help="a grid / random sweep over config keys and seeds")
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (see sweeps/example.toml)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument(
        "--address",
        help="Ray cluster address (auto, HOST:6379, ray://...), with --backend ray only (an "
        "error otherwise); default: a new local Ray instance",
    )
    p.add_argument("--out", help="sweep directory (default runs/sweep-STEM)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out")
    p.add_argument(
        "--workers",
        type=_positive(int),
        help="local processes (default min(points, CPUs)); CPUs of a local Ray instance",
    )
    p.set_defaults(func=cmd_sweep)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``armrl`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, SceneError, URDFError) as exc:
        print(f"armrl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except TrainingError as exc:
        print(f"armrl {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"armrl {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a reader that stopped early (| head)
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - nothing more reaches the pipe
            if args.command == "train":
                print(
                    "armrl train: stopped: its output was closed; the checkpoint of the last "
                    "cycle is kept: armrl train --resume DIR goes on",
                    file=sys.stderr,
                )
        return 141  # 128 + SIGPIPE, as a shell reports a process killed by a closed pipe
    except OSError as exc:  # the file system refused: the work itself failed
        where = f": {exc.filename}" if exc.filename else ""
        print(f"armrl {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
