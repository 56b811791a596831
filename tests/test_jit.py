"""Compiled kernels stay fresh: an edit to a module that a cached kernel inlines recompiles
that kernel (:mod:`armrl.jit`).

numba checks a cached function against its own source file only.  The fused training
loop (``armrl/train/fused.py``) inlines the tile coder (``armrl/learn/tiles.py``), so on
a copy of the package this test changes a constant of the tile coder's hash and checks
that the next run recompiles the loop and uses the new value, while an unchanged tree
loads the loop from the cache.
"""

from __future__ import annotations

import copy
import gc
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba as nb
import numpy as np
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


def _nest(stages: int):
    """A fresh chain of ``inline="always"`` functions, each with a loop and branches and
    variables live across its blocks, and the plain Python function they compute."""

    def leaf(x, k):
        total = 0.0
        for i in range(k):
            if x[i] > 0.5:
                total += x[i] * i
            elif x[i] < 0.1:
                total -= 1.0
            else:
                total *= 0.5
        return total

    def wrap(inner):
        def outer(x, k):
            a = inner(x, k)
            b = inner(x, k - 1) if k > 1 else 0.0
            return a - 2.0 * b

        return outer

    python, compiled = leaf, leaf
    for _ in range(stages):
        python, compiled = wrap(python), wrap(nb.njit(inline="always")(compiled))
    return nb.njit(compiled), python


def test_the_inliners_copies_share_one_scope_and_compute_the_same(monkeypatch):
    """numba's inliner copied a callee's whole scope once per block; with
    :func:`armrl.jit.share_scope_copies` (applied on import) a copy of an inlined IR copies
    it once, and the compiled function computes what Python does, as it does without it."""
    from numba.core import inline_closurecall as icc
    from numba.core import ir

    assert jit.SHARED_SCOPE_COPIES  # the installed numba has the form it expects
    assert jit.share_scope_copies()  # applying it again changes nothing
    copies = []

    def counting(self, memo):
        if self.parent is not None:  # a function's scope, not the global one
            copies.append(self)
        new = object.__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            setattr(new, key, copy.deepcopy(value, memo))
        return new

    monkeypatch.setattr(ir.Scope, "__deepcopy__", counting, raising=False)
    x = np.random.default_rng(3).random(40)
    sites = 2 + 2 * 2  # the outer function inlines twice, each inlined copy twice again
    compiled, python = _nest(2)
    for k in (1, 7, 40):
        assert compiled(x, k) == python(x, k)
    assert len(copies) == 2 * sites  # two copies (callee, original) per call site
    monkeypatch.setattr(icc, "copy", copy)  # numba's own inliner
    monkeypatch.setattr(icc.InlineWorker, "inline_ir", icc.InlineWorker.inline_ir.__wrapped__)
    copies.clear()
    compiled, python = _nest(2)
    for k in (1, 7, 40):
        assert compiled(x, k) == python(x, k)
    assert len(copies) > 4 * 2 * sites  # a copy per block


def test_the_garbage_collector_pauses_while_numba_compiles():
    """:func:`armrl.jit.pause_gc_while_compiling` (registered on import): collection is off
    during a compile and on again after it."""
    from numba.core import event

    seen = []

    class Probe(event.Listener):
        def on_start(self, ev):
            seen.append(gc.isenabled())

        def on_end(self, ev):
            pass

    assert gc.isenabled()
    with event.install_listener("numba:compile", Probe()):
        compiled, python = _nest(1)
        assert compiled(np.linspace(0, 1, 9), 9) == python(np.linspace(0, 1, 9), 9)
    assert seen and not any(seen) and gc.isenabled()
