"""The ``armrl`` command line.

Commands
--------
``armrl info [--scene FILE] [--urdf FILE] [--package-dir DIR]``
    Describe an arm and its scene; ``--package-dir`` (repeatable, on every command that
    takes ``--urdf`` or ``--scene``) holds the packages of the URDF's ``package://`` meshes.
``armrl scene make --urdf FILE [--package-dir DIR] [--seed S] -o SCENE.toml``
    Write a scene fitted to a planar arm (:mod:`armrl.tools.scenemake`).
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

Exit statuses are listed in ``armrl --help`` (:data:`armrl.cli.parser.EXIT_STATUS`).

The package: :mod:`~armrl.cli.parser` (every option and its bounds),
:mod:`~armrl.cli.options` (the bounded types and output checks) and
:mod:`~armrl.cli.commands` (what each subcommand does).
"""

from __future__ import annotations

import contextlib
import os
import sys

from armrl.cli.parser import build_parser
from armrl.errors import ConfigError, SceneError, TrainingError, URDFError

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``armrl`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    sub = {"urdf": "urdf_command", "scene": "scene_command"}.get(args.command)
    name = " ".join(["armrl", args.command] + ([getattr(args, sub)] if sub else []))
    try:
        return args.func(args)
    except (ConfigError, SceneError, URDFError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except TrainingError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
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
        print(f"{name}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
