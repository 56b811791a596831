"""What each ``armrl`` subcommand does, given its parsed arguments: the ``cmd_*`` functions,
each returning the exit status (the parser is :mod:`armrl.cli.parser`)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path

from armrl.cli.options import check_output
from armrl.errors import ConfigError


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

        return train_view(trainer, host=args.host)

    return run_session(trainer, out, wall, open_view if args.view else None)


def cmd_view(args: argparse.Namespace) -> int:
    """``armrl view``: replay lane 0's greedy policy (a baseline run's first seed's) in the
    browser or as a static page."""
    from armrl.tools.baseline import baseline_trials, is_baseline, read_baseline, scene_of
    from armrl.train.runs import load_run
    from armrl.viz import Viewer, ViewerError, record_trials
    from armrl.viz.record import Trial

    if args.html:
        check_output(args.html, "--html")
    run = Path(args.run)
    if is_baseline(run):
        config = read_baseline(run)
        seed, recorded = baseline_trials(run, args.trials, seed=args.seed)
        trials = [Trial(q, event) for q, event in recorded]
        scene, whose = scene_of(config), f"the SB3 model of seed {seed}"
    else:
        config, scene, agent = load_run(run)
        trials = record_trials(scene, agent, config.control, args.trials, seed=args.seed)
        whose = "lane 0"
    events = {}
    for trial in trials:
        events[trial.event] = events.get(trial.event, 0) + 1
    print(f"{config.experiment}: {whose}, greedy, {len(trials)} trial(s): {events}")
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
    """``armrl evaluate``: saved agents with and without exploration (the mean over the
    seeds, and the lowest and highest seed's successes)."""
    from armrl.tools.baseline import evaluate_baseline, finished_seeds, is_baseline, read_baseline
    from armrl.train.runs import load_run
    from armrl.train.trainer import evaluate

    run = Path(args.run)
    if is_baseline(run):
        config = read_baseline(run)
        models = len(finished_seeds(run))
        print(f"{config.experiment}: {models} SB3 model(s), {args.trials} trials each")

        def results(greedy: bool) -> dict:
            return evaluate_baseline(run, args.trials, greedy, seed=args.seed)
    else:
        config, scene, agent = load_run(run)
        print(f"{config.experiment}: {agent.batch} agent(s), {args.trials} trials each")

        def results(greedy: bool) -> dict:
            return evaluate(scene, agent, config.control, args.trials, greedy, seed=args.seed)

    if is_baseline(run) and config.algorithm == "td3":
        print("(TD3's policy is deterministic: its exploring row is the greedy policy too)")
    for greedy in (False, True):
        res = results(greedy)
        label = "greedy     " if greedy else "exploring  "
        succ = res["successes"]
        print(
            f"{label} successes {succ.mean():8.1f}/{args.trials} "
            f"(seeds {succ.min():.0f}-{succ.max():.0f})  "
            f"steps/trial {res['mean_steps'].mean():6.2f}  "
            f"collisions {res['collisions'].mean():7.1f}  "
            f"limits {res['joint_limits'].mean():7.1f}  "
            f"timeouts {res['timeouts'].mean():7.1f}"
        )
    return 0


def cmd_baseline(args: argparse.Namespace) -> int:
    """``armrl baseline``: an SB3 algorithm on the task (:mod:`armrl.tools.baseline`)."""
    from armrl.config import from_table
    from armrl.tools.baseline import BaselineConfig, sb3_kwargs, train_baseline
    from armrl.tools.baseline_jobs import train_jobs

    scene = args.scene or ""
    if scene and Path(scene).exists():
        scene = str(Path(scene).resolve())
    table = {
        "algorithm": args.algorithm,
        "control": args.control,
        "hyperparameters": args.hyperparameters,
        "steps": args.steps,
        "seeds": args.seeds,
        "seed": args.seed,
        "lanes": args.lanes,
        "trials": args.trials,
        "threads": args.threads,
        "scene": scene,
        "settings": args.sb3,
        "normalize": args.normalize,
    }
    if args.max_torque is not None:
        table["max_torque"] = args.max_torque
    config = from_table(BaselineConfig, table)  # range checks, naming the key
    sb3_kwargs(config)  # each setting an argument of the algorithm
    default = f"runs/{config.experiment}-{time.strftime('%Y%m%d-%H%M%S')}"
    out = _baseline_out(args.out or default, args.force)
    jobs = f", {args.jobs} at a time" if args.jobs > 1 else ""
    print(f"{config.label}: {config.seeds} seed(s) x {config.steps} env steps on "
          f"{config.lanes} lanes{jobs} -> {out}")  # fmt: skip
    if args.jobs > 1:
        train_jobs(out, config, args.jobs)
    else:
        train_baseline(out, config)
    return 0


def _baseline_out(text: str, force: bool) -> Path:
    """The ``--out`` of a baseline run: a new folder, or with ``force`` one whose run (its
    files, models and the parts a stopped ``--jobs`` run left) is deleted first.

    Raises
    ------
    armrl.ConfigError
        For a folder that holds a run, without ``force``; or anything else, with it
        (nothing is deleted then).
    """
    from armrl.tools.baseline import weight_files
    from armrl.tools.baseline_jobs import parts_folder, remove_parts
    from armrl.train.runs import check_clearable, clear_run

    out = check_output(text, "--out", folder=True)
    if not (out.exists() and any(out.iterdir())):
        return out
    if not force:
        raise ConfigError(f"--out {out}: holds a run; add --force to replace it")
    parts = parts_folder(out)
    weights = weight_files(out, removable=True)
    check_clearable(out, [*weights, *([parts] if parts else [])])
    remove_parts(out)  # checks every part before it deletes any
    clear_run(out, weights)
    return out


def cmd_merge(args: argparse.Namespace) -> int:
    """``armrl merge``: baseline runs of different seeds as one."""
    from armrl.tools.baseline import is_baseline
    from armrl.tools.baseline_jobs import check_parts, merge_baselines

    runs = [Path(run) for run in args.runs]
    for run in runs:
        if not is_baseline(run):
            raise ConfigError(f"{run}: not a run directory of armrl baseline")
    out = Path(args.out)
    for run in runs:
        mine, theirs = out.resolve(), run.resolve()
        if mine.is_relative_to(theirs) or theirs.is_relative_to(mine):
            raise ConfigError(
                f"--out {out}: is, holds or is inside one of the runs merged ({run}); "
                "choose another folder"
            )
    check_parts(runs)  # before --force deletes anything
    out = _baseline_out(args.out, args.force)
    summary = merge_baselines(runs, out, extra={"merged_from": [str(run) for run in runs]})
    seeds = ", ".join(summary["seeds"])
    print(f"{summary['experiment']}: seeds {seeds} of {len(runs)} runs -> {out}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """``armrl compare``: runs side by side (:mod:`armrl.tools.compare`)."""
    from armrl.tools import compare
    from armrl.train.runs import read_metrics

    out = check_output(args.out, "--out", folder=True)
    runs = []
    for run in map(Path, args.runs):
        if not (run / "summary.json").is_file():
            raise ConfigError(f"{run}: not a finished run (no summary.json)")
        read_metrics(run)
        runs.append(compare.curves(run))
    out.mkdir(parents=True, exist_ok=True)
    evaluations = {}
    if args.greedy_trials:
        for c in runs:
            evaluations[c["run"]] = compare.greedy(Path(c["run"]), args.greedy_trials)
    text = compare.table(runs, evaluations) + "\n\n" + compare.speed_table(runs)
    (out / "compare.md").write_text(text + "\n")
    compare.figure(runs, out / "compare.png", args.title)
    print(text)
    print(f"wrote {out / 'compare.md'} and {out / 'compare.png'}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``armrl reproduce``: Table 2 and Figures 2-4 (:mod:`armrl.tools.reproduce`), or with
    ``--links`` a reproduction per arm (:mod:`armrl.tools.links`)."""
    from armrl.train.presets import EXPERIMENTS

    out = check_output(args.out, "--out", folder=True)
    experiments = tuple(args.experiments.split(",")) if args.experiments else EXPERIMENTS
    common = {
        "budget": args.budget,
        "cycles": args.cycles,
        "seeds": args.seeds,
        "trials": args.trials,
        "package_dirs": tuple(args.package_dir or ()),
        "experiments": experiments,
        "table1": args.table1,
        "force": args.force,
        "resume": args.resume,
    }
    if args.links:
        from armrl.tools.links import reproduce_links

        planner = {} if args.planner_starts is None else {"planner_starts": args.planner_starts}
        result = reproduce_links(out, links=args.links, **common, **planner)
        table = out / "links.md"
    else:
        from armrl.tools.reproduce import reproduce

        if args.planner_starts is not None:
            raise ConfigError("--planner-starts: applies with --links only")
        result = reproduce(out, scene_path=args.scene, **common)
        table = out / "table2.md"
    print(table.read_text())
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
        raise ConfigError(str(exc)) from None
    arm = load_arm(args.output)  # what we write must load
    print(f"wrote {args.output}: {arm.n_joints} links, reach {arm.reach()[1]:.3f} m")
    return 0


def cmd_scene_make(args: argparse.Namespace) -> int:
    """``armrl scene make``: write a scene fitted to an arm (:mod:`armrl.tools.scenemake`)."""
    from armrl.model.scene import load_scene
    from armrl.tools.scenemake import make_scene

    out = check_output(args.output, "-o")
    started = time.perf_counter()
    made = make_scene(args.urdf, out, package_dirs=args.package_dir or (), seed=args.seed)
    with warnings.catch_warnings():  # the URDF's warnings were shown once already
        warnings.simplefilter("ignore")
        load_scene(out)  # what we write must load
    d, m, y = made.destination, made.measure, made.dynamics
    print(f"wrote {out} in {time.perf_counter() - started:.1f} s")
    print(
        f"destination {d.goal.tolist()} (tolerance {d.tolerance:g} m): {d.branches} IK "
        f"branch(es), {len(d.solutions)} representative solution(s), all collision-free: "
        f"{bool(m.free.all())}"
    )
    print(
        f"{len(made.obstacles)} obstacles: the straight joint-space paths to every "
        f"representative collide from {m.share:.1%} of {m.starts} collision-free starts"
    )
    print(
        f"time step {y.dt:g} s x {y.substeps} substeps (Eq. 7 stable below {y.bounds[1]:.3g} s "
        f"on this arm), k1 = {y.k1:g}, k2 = {y.k2:g}, {y.max_steps} steps per trial"
    )
    if y.max_torque is not None:
        print(
            f"max_torque {y.max_torque:g} Nm for {y.missing} (effort 0 in the URDF): twice the "
            f"largest gravity torque ({y.holding:.3g} Nm) plus {y.alpha:.3g} rad/s^2 times the "
            f"largest inertia ({y.inertia:.3g} kg m^2), rounded up"
        )
    if m.share < 0.3 or not m.free.all():
        print(
            f"armrl scene make: warning: only {m.share:.1%} of the starts are blocked, or an IK "
            "solution touches an obstacle: try another --seed",
            file=sys.stderr,
        )
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """``armrl info``: describe an arm and its scene."""
    from armrl.model.plane import describe
    from armrl.model.scene import load_scene

    scene = load_scene(args.scene, urdf=args.urdf, package_dirs=args.package_dir or ())
    arm = scene.arm
    print(f"scene {scene.config.name} ({scene.path})")
    print(f"arm {arm.path}: {arm.n_joints} joints {arm.joint_names}")
    print(f"plane: {describe(arm.plane)}")
    g = arm.model.gravity.linear
    print(f"gravity {arm.gravity.tolist()} m/s^2 (world); in the plane ({g[0]:.4g}, {g[1]:.4g})")
    for k, name in enumerate(arm.joint_names):
        limits = (
            "no limits (angle kept in [-pi, pi))"
            if arm.continuous[k]
            else f"limits [{arm.lower[k]:+.3f}, {arm.upper[k]:+.3f}] rad"
        )
        print(f"  {name}: {limits}, effort {arm.effort[k]:g} Nm")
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
    from armrl.model.scene import load_scene

    if args.max_torque is not None and not args.max_torque > 0:
        raise ConfigError(f"--max-torque: must be > 0, got {args.max_torque}")
    scene = load_scene(args.scene, package_dirs=args.package_dir or ())
    env = ArmEnv(scene, control=args.control, max_torque=args.max_torque)
    obs, info = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    events: dict = {}
    trials, steps = 0, 0
    started = time.perf_counter()
    while steps < args.steps:
        obs, r, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            trials += 1
            events[info["event"]] = events.get(info["event"], 0) + 1
            obs, info = env.reset()
    wall = time.perf_counter() - started
    shares = ", ".join(f"{k} {100 * v / max(trials, 1):.1f} %" for k, v in sorted(events.items()))
    scale = "/".join(f"{x:.3g}" for x in env.action_scale)
    unit = "Nm" if args.control == "torque" else "rad"
    print(
        f"random policy ({args.control}, an action of 1 = {scale} {unit}): {steps} steps, "
        f"{trials} trials ({shares}), {steps / wall:.0f} steps/s"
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
            package_dirs=args.package_dir or (),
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
    if report["failures"]:
        print(
            f"armrl crosscheck: error: {len(report['failures'])} figure(s) out of tolerance",
            file=sys.stderr,
        )
        return 1
    return 0
