"""Compiled kernels stay fresh: an edit to a module that a cached kernel inlines recompiles
that kernel (:mod:`armrl.jit`).

numba checks a cached function against its own source file only.  The fused training
loop (``armrl/train/fused.py``) inlines the tile coder (``armrl/learn/tiles.py``), so on
a copy of the package this test changes a constant of the tile coder's hash and checks
that the next run recompiles the loop and uses the new value, while an unchanged tree
loads the loop from the cache.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import armrl
from armrl import jit

PACKAGE = Path(armrl.__file__).resolve().parent
HASH_CONSTANT = "np.uint64(0xBF58476D1CE4E5B9)"  # a multiplier of the tile coder's hash

RUN = """
import dataclasses, json
import numpy as np
from armrl.learn.tiles import CMACConfig
from armrl.train import fused
from armrl.train.presets import preset
from armrl.train.trainer import Trainer

config = preset("ahc-pos", trials=3, seeds=1)
agent = dataclasses.replace(config.agent, cmac=CMACConfig(max_cells=64))  # hashed tilings
trainer = Trainer(dataclasses.replace(config, agent=agent))
before = trainer.compiling()  # what armrl train's compile notice asks
trainer.run_cycle()  # the fused loop
stats = fused.ahc_steps.stats
print(json.dumps({
    "compiling": [before, trainer.compiling()],
    "hits": sum(stats.cache_hits.values()),
    "misses": sum(stats.cache_misses.values()),
    "weights": trainer.agent.weights.tolist(),
    "cells": trainer.agent.coder.indices(np.full((1, 4), 0.3)).tolist(),
}))
"""


def _run(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["PYTHONPATH"] = str(root)
    done = subprocess.run(
        [sys.executable, "-c", RUN], cwd=root, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_sources_digest_covers_what_the_kernels_inline():
    assert len(jit.SOURCES) == 64
    text = (PACKAGE / "learn" / "tiles.py").read_text()
    assert HASH_CONSTANT in text  # the constant the slow test below edits


@pytest.mark.slow
def test_an_edit_to_an_inlined_module_recompiles_the_kernels_that_inline_it(tmp_path: Path):
    shutil.copytree(PACKAGE, tmp_path / "armrl", ignore=shutil.ignore_patterns("__pycache__"))
    first = _run(tmp_path)
    again = _run(tmp_path)
    assert first["misses"] == 1 and again == {
        **first,
        "hits": 1,
        "misses": 0,
        "compiling": [False, False],
    }
    assert first["compiling"] == [True, False]  # the notice comes on the first run only
    tiles = tmp_path / "armrl" / "learn" / "tiles.py"
    tiles.write_text(tiles.read_text().replace(HASH_CONSTANT, "np.uint64(0x94D049BB133111EB)"))
    edited = _run(tmp_path)
    assert edited["misses"] == 1 and edited["hits"] == 0  # fused.py itself is unchanged
    assert edited["compiling"] == [True, False]
    assert edited["cells"] != first["cells"]  # the tile coder's own kernel uses the new hash
    assert edited["weights"] != first["weights"]  # ... and so does the fused loop
