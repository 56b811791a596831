"""A reproduction's first run compiles its later kernels in a second process
(:mod:`armrl.tools.precompile`, issue 17's short first run)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from armrl.jit import cached
from armrl.sim.step import control_step
from armrl.tools import precompile
from armrl.tools.precompile import Precompiler, warm_up
from armrl.tools.reproduce import reproduce
from armrl.train import fused
from armrl.train.presets import preset

EXPERIMENTS = ("ahc-pos", "ahc-tor", "q-pos", "q-tor")


def _configs():
    return [preset(name, trials=5, seeds=1, cycles=1) for name in EXPERIMENTS]


def test_nothing_left_to_compile_starts_no_process(monkeypatch):
    lines = []
    monkeypatch.setattr(fused, "compiled", lambda kind: True)
    monkeypatch.setattr(precompile, "cached", lambda dispatcher: True)
    with Precompiler(_configs(), lines.append) as pre:
        assert pre.process is None and pre.kinds == []
        pre.wait("q")  # returns at once
    assert lines == []


def test_one_core_starts_no_process(monkeypatch):
    lines = []
    monkeypatch.setattr(fused, "compiled", lambda kind: False)
    monkeypatch.setattr(precompile, "cores", lambda: 1)
    with Precompiler(_configs(), lines.append) as pre:
        assert pre.process is None and pre.kinds == ["q"]  # the first experiment's is AHC
        pre.wait("q")
    assert lines == []


def test_warm_up_leaves_the_kernels_in_numbas_cache():
    """What the second process runs, here in this one: afterwards the Q kernel and the
    figures' kernels are in numba's cache (compiled here, or there already)."""
    warm_up(_configs(), ["q"])
    assert fused.compiled("q") and cached(control_step)


RUN = """
import json, sys
from pathlib import Path
from armrl.tools.reproduce import reproduce
from armrl.train import fused

lines = []
reproduce(Path(sys.argv[1]), cycles=1, trials=20, seeds=2, greedy_trials=3, log=lines.append)
print(json.dumps({
    "lines": lines,
    "ahc": [sum(fused.ahc_steps.stats.cache_hits.values()),
            sum(fused.ahc_steps.stats.cache_misses.values())],
    "q": [sum(fused.q_steps.stats.cache_hits.values()),
          sum(fused.q_steps.stats.cache_misses.values())],
}))
"""


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_a_cold_reproduction_loads_the_q_kernel_the_second_process_compiled(tmp_path: Path):
    """With an empty numba cache, the reproduction compiles AHC's kernel itself and loads
    Q's from the cache, where the second process left it; its results are those of a
    reproduction that compiled nothing (this process's, with kernels cached or not)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    cold = subprocess.run(
        [sys.executable, "-c", RUN, str(tmp_path / "cold")],
        capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    assert cold.returncode == 0, cold.stderr[-2000:]
    seen = json.loads(cold.stdout.strip().splitlines()[-1])
    started = [line for line in seen["lines"] if "in a second process" in line]
    assert started == [
        "compiling the Q training kernel and the figures' kernels in a second process "
        "while the first experiment trains"
    ]
    assert seen["ahc"] == [0, 1] and seen["q"] == [1, 0]  # compiled here; loaded
    reproduce(tmp_path / "here", cycles=1, trials=20, seeds=2, greedy_trials=3, log=print)
    for name in ("metrics.csv", "table2.csv"):
        assert (tmp_path / "cold" / name).read_bytes() == (tmp_path / "here" / name).read_bytes()
