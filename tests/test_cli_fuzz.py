"""Whatever a user types, ``armrl`` answers with an exit status of 0, 1 or 2 and, when it
refuses, one line that says why: never a traceback (issue 13).

Hypothesis builds argument lists for every subcommand from valid and invalid values:
numbers at and beyond their bounds, words where numbers belong, non-finite floats, and
paths that are missing, unwritable, a file where a folder belongs, a folder of other
people's files, a corrupt run.  Options that set how much work a valid command does
(``--trials``, ``--cycles``, ``--seconds`` ...) are always given, from small values, so
that a valid command finishes in seconds.  ``armrl view`` always writes ``--html`` (it
would serve forever otherwise); a valid ``armrl bench`` (minutes) and ``armrl sweep
--backend ray`` (a Ray instance) are left to their own tests.

The fast test is derandomized, so CI sees the same examples every run; the ``slow`` one
explores further with new random examples.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armrl.cli import main

FRESH = itertools.count()

# (valid, invalid) values: numbers at their bounds and beyond, words, non-finite floats
INTS = (["0", "1", "2"], ["-1", "abc", "1.5", "", "99999999999999999999"])
SMALL = (["1", "2"], ["-1", "0", "abc", "1.5"])  # options that set the amount of work
FLOATS = (["0", "0.02", "0.5", "1"], ["-1", "nan", "inf", "-inf", "x"])
POSITIVE_FLOATS = (["0.02", "0.5", "1"], ["0", "-1", "nan", "inf", "-inf", "x"])
SEEDS = (["0", "7", "4294967295"], ["-1", "4294967296", "99999999999999999999", "s"])


@pytest.fixture(scope="module")
def paths(tmp_path_factory) -> dict[str, str]:
    """Named paths, each in one of the states a careless user meets."""
    root = tmp_path_factory.mktemp("fuzz")
    (root / "afile").write_text("not a folder\n")
    (root / "foreign").mkdir()
    (root / "foreign" / "thesis.tex").write_text("\\documentclass{article}\n")
    (root / "empty").mkdir()
    run = root / "run"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["train", "ahc-pos", "--cycles", "1", "--trials", "3", "--out", str(run)]) == 0
    corrupt = root / "corrupt"
    corrupt.mkdir()
    (corrupt / "config.toml").write_text("experiment = [\n")
    (corrupt / "checkpoint.npz").write_bytes(b"PK\x03\x04 not a zip")
    broken = root / "broken"  # a good config.toml, garbage where the learners are
    shutil.copytree(run, broken)
    for name in ("agents.npz", "checkpoint.npz"):
        (broken / name).write_bytes(b"garbage")
    (root / "bad.toml").write_text("this is = = not toml\n")
    (root / "sweep.toml").write_text(
        'experiment = "ahc-pos"\nseeds = 1\n[config]\ntrials = 2\ncycles = 1\n'
        '[grid]\n"agent.alpha" = [0.1]\n'
    )
    return {
        "root": str(root),
        "missing": str(root / "missing" / "deeper" / "x"),
        "missing_parent": str(root / "nodir" / "out.html"),
        "file_in_the_way": str(root / "afile" / "sub"),
        "a_file": str(root / "afile"),
        "foreign": str(root / "foreign"),
        "empty": str(root / "empty"),
        "unwritable": "/proc/armrl-fuzz/out",
        "run": str(run),
        "corrupt": str(corrupt),
        "broken": str(broken),
        "bad_toml": str(root / "bad.toml"),
        "sweep": str(root / "sweep.toml"),
        "system_file": "/etc/hostname",
    }


OUTPUTS = [
    "fresh",  # a new path below an existing folder, a different one every time
    "missing",
    "missing_parent",
    "file_in_the_way",
    "a_file",
    "foreign",
    "empty",
    "unwritable",
    "run",
    "corrupt",
]
SCENES = ["paper", "three_link", "nonsense", "bad_toml", "a_file", "missing", "empty"]
ARMS = ["two_link", "three_link", "nonsense", "system_file", "bad_toml", "empty"]
RUNS = ["run", "corrupt", "broken", "empty", "missing", "a_file", "foreign"]
PACKAGE_DIRS = ["empty", "missing", "a_file"]  # --package-dir: an existing folder first


def _path(names: list[str]):
    """A path of the fixture by name, the first name (the valid one) half of the time."""
    return st.one_of(st.just(names[0]), st.sampled_from(names)).map(lambda n: ("path", n))


def _options(table: dict[str, st.SearchStrategy], always: tuple[str, ...] = ()):
    """Argument pairs: every option in ``always`` and any subset of the others."""
    optional = sorted(set(table) - set(always))
    chosen = st.lists(st.sampled_from(optional), unique=True) if optional else st.just([])
    return chosen.flatmap(
        lambda names: st.tuples(*(table[n] for n in (*always, *names))).map(
            lambda values, names=names: [
                part
                for flag, value in zip((*always, *names), values, strict=True)
                for part in ([flag] if value is True else [flag, value])
            ]
        )
    )


def _values(valid, invalid=()):
    """One of ``valid`` or ``invalid``; a valid one three times in four, so that many whole
    commands are valid and run."""
    everything = st.sampled_from([*valid, *invalid])
    return st.one_of(st.sampled_from(valid), everything) if valid else everything


FLAG = st.just(True)
REPRODUCE = {  # the options armrl reproduce takes with and without --links
    "--cycles": _values(*SMALL),
    "--trials": _values(*SMALL),
    "--seeds": _values(["1"], ["0", "x"]),
    "--experiments": _values(["ahc-pos", "q-tor"], ["ahc-pos,nonsense", ""]),
    "--budget": _values(["quick", "paper"], ["huge"]),
    "--out": _path(OUTPUTS),
    "--force": FLAG,
    "--resume": FLAG,
}
SIZE = ("--cycles", "--trials", "--seeds", "--experiments")  # always given: seconds of work
COMMANDS = {
    "info": st.just(["info"]).flatmap(
        lambda head: _options(
            {
                "--scene": _path(SCENES),
                "--urdf": _path(ARMS),
                "--package-dir": _path(PACKAGE_DIRS),
            }
        ).map(lambda rest: head + rest)
    ),
    "urdf": _options(
        {
            "--links": _values(["1", "2", "3"], ["-2", "0", "x"]),
            "--lengths": _values(["0.5"], ["-1", "nan", "x"]),
            "--masses": _values(["0.5"], ["0", "inf"]),
            "--radius": _values(*POSITIVE_FLOATS),
            "--effort": _values(*POSITIVE_FLOATS),
            "--name": _values(["arm", "a<b&c"], [""]),
            "-o": _path(OUTPUTS),
        },
        always=("--links", "-o"),
    ).map(lambda rest: ["urdf", "make", *rest]),
    "scene": _options(
        {
            "--urdf": _path(ARMS),
            "--package-dir": _path(PACKAGE_DIRS),
            "--seed": _values(*SEEDS),
            "-o": _path(OUTPUTS),
        },
        always=("--urdf", "-o"),
    ).map(lambda rest: ["scene", "make", *rest]),
    "demo": _options(
        {
            "--steps": _values(*SMALL),
            "--control": _values(["torque", "position"], ["speed"]),
            "--seed": _values(*SEEDS),
            "--scene": _path(SCENES),
        },
        always=("--steps",),
    ).map(lambda rest: ["demo", *rest]),
    "train": st.tuples(
        _values(["ahc-pos", "q-tor", "--resume"], ["nonsense"]),
        _options(
            {
                "--cycles": _values(*SMALL),
                "--trials": _values(*SMALL),
                "--seeds": _values(["1", "2"], ["-1", "0", "4097", "x"]),
                "--seed": _values(*SEEDS),
                "--threads": _values(["0", "1", "2"], ["-1", "65", "x"]),
                "--scene": _path(SCENES),
                "--urdf": _path(ARMS),
                "--package-dir": _path(PACKAGE_DIRS),
                "--config": _path(["bad_toml", "missing", "a_file", "run"]),
                "--set": _values(["agent.beta=0.001"], ["agent.beta=x", "nokey", "a.b.c=1"]),
                "--out": _path(OUTPUTS),
                "--force": FLAG,
                "--table1": FLAG,
            },
            always=("--cycles", "--trials"),
        ),
        _path(RUNS),
    ).map(
        lambda t: (
            ["train", "--resume", t[2], *t[1]] if t[0] == "--resume" else ["train", t[0], *t[1]]
        )
    ),
    "reproduce": st.one_of(
        _options(
            {
                **REPRODUCE,
                "--scene": _path(SCENES),
                "--planner-starts": _values([], SMALL[0]),  # refused without --links
            },
            always=(*SIZE, "--out"),
        ),
        _options(  # --links: an arm or two, and a planner of few starts
            {
                **REPRODUCE,
                "--links": _values(["2", "3"], ["7", "x", "3,3", "", "2,,3", "1"]),
                "--planner-starts": _values(*SMALL),
                "--scene": _path(SCENES),  # not with --links: a usage error
            },
            always=("--links", "--planner-starts", *SIZE, "--out"),
        ),
    ).map(lambda rest: ["reproduce", *rest]),
    "evaluate": st.tuples(
        _path(RUNS),
        _options({"--trials": _values(*SMALL), "--seed": _values(*SEEDS)}, always=("--trials",)),
    ).map(lambda t: ["evaluate", t[0], *t[1]]),
    "view": st.tuples(
        _path(RUNS),
        _options(
            {
                "--html": _path(OUTPUTS),
                "--trials": _values(*SMALL),
                "--seed": _values(*SEEDS),
                "--port": _values([], ["-1", "0", "65536", "x"]),
            },
            always=("--html",),
        ),
    ).map(lambda t: ["view", t[0], *t[1]]),
    "crosscheck": _options(
        {
            "--trajectories": _values(*SMALL),
            "--seconds": _values(["0.02"], ["-1", "0", "nan", "inf", "x"]),
            "--configurations": _values(*SMALL),
            "--band": _values(*FLOATS),
            "--seed": _values(*SEEDS),
            "--accel-tol": _values(*FLOATS),
            "--horizon": _values(*POSITIVE_FLOATS),
            "--collision-tol": _values(*INTS),
            "--perturb-mass": _values(*POSITIVE_FLOATS),
            "--perturb-obstacles": _values(*FLOATS),
            "--scene": _path(SCENES),
            "--urdf": _path(ARMS),
            "--no-mujoco": FLAG,
            "--json": FLAG,
        },
        always=("--trajectories", "--seconds", "--configurations"),
    ).map(lambda rest: ["crosscheck", *rest]),
    "bench": st.sampled_from(
        [["bench", "--help"], ["bench", "--quick", "--bogus"], ["bench", "x"]]
    ),
    "sweep": st.tuples(
        _path(["sweep", "bad_toml", "missing", "a_file", "empty"]),
        _options(
            {
                "--out": _path(OUTPUTS),
                "--workers": _values(["1"], ["-1", "0", "x"]),
                "--backend": _values(["local"], ["bogus"]),
                "--resume": FLAG,
                "--address": _values([], ["auto"]),
            }
        ),
    ).map(lambda t: ["sweep", t[0], *t[1]]),
}


def _resolve(argv: list, paths: dict[str, str]) -> list[str]:
    """The argument list with each ``("path", NAME)`` replaced by the fixture's path (a
    packaged name such as ``paper`` stays as it is)."""
    out = []
    for a in argv:
        if isinstance(a, tuple) and a[1] == "fresh":
            a = ("path", str(Path(paths["root"]) / f"fresh{next(FRESH)}"))
        out.append(paths.get(a[1], a[1]) if isinstance(a, tuple) else a)
    return out


def _check(argv: list, paths: dict[str, str]) -> int:
    """Run ``armrl ARGV`` in this process and check how it ended; return its exit status."""
    args = _resolve(argv, paths)
    err = io.StringIO()
    with (
        contextlib.chdir(paths["root"]),  # default outputs (runs/, reproduction/) land here
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(err),
    ):
        try:
            code = main(args)
        except SystemExit as exit_:  # argparse: usage errors, --help
            code = exit_.code
    text, shown = err.getvalue(), " ".join(args)
    assert code in (0, 1, 2), f"armrl {shown}: exit status {code}\n{text}"
    assert "Traceback" not in text, f"armrl {shown}:\n{text}"
    if code:  # a refusal or a failure says so, on a line that starts with the command
        assert any(line.startswith("armrl") for line in text.splitlines()), f"armrl {shown}"
    return code


ANY_COMMAND = st.sampled_from(sorted(COMMANDS)).flatmap(lambda name: COMMANDS[name])
FUZZ = settings(deadline=None, suppress_health_check=list(HealthCheck), database=None)


def fuzz(**kwargs) -> settings:
    """Hypothesis settings of these tests: no deadline, no example database."""
    return settings(FUZZ, **kwargs)


@fuzz(max_examples=80, derandomize=True)
@given(argv=ANY_COMMAND)
def test_any_arguments_give_one_line_and_a_known_exit_status(paths, argv):
    _check(argv, paths)


@pytest.mark.slow
@fuzz(max_examples=300)
@given(argv=ANY_COMMAND)
def test_any_arguments_explored_further(paths, argv):
    _check(argv, paths)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_subcommand_is_fuzzed(paths, name):
    """Each subcommand's strategy draws argument lists that run to the end, not only usage
    errors: a few of them, derandomized, with the same checks."""
    codes = []

    @fuzz(max_examples=10, derandomize=True)
    @given(argv=COMMANDS[name])
    def check(argv):
        codes.append(_check(argv, paths))

    check()
    if name != "bench":  # a valid bench is minutes of measurement: tests/test_bench.py
        assert 0 in codes, f"no valid armrl {name} among {len(codes)} examples: {codes}"


def test_help_of_every_option_states_its_default():
    """``--help`` of every subcommand names each option's default (or says it is required)."""
    from armrl.cli.options import DefaultsFormatter
    from armrl.cli.parser import build_parser

    def parsers(parser):
        yield parser
        for action in parser._actions:  # argparse keeps subparsers only here
            if isinstance(action.choices, dict):
                for sub in action.choices.values():
                    yield from parsers(sub)

    missing = []
    for parser in parsers(build_parser()):
        formatter = DefaultsFormatter(parser.prog)
        for action in parser._actions:
            if not action.option_strings or action.dest == "help":
                continue
            text = formatter._get_help_string(action) or ""
            if "default" not in text and "required" not in text:
                missing.append(f"{parser.prog} {action.option_strings[0]}")
    assert not missing, f"options whose help states no default: {missing}"
