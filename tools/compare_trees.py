"""Training speed of one armrl tree, for comparing two trees (two commits) in one session.

Times ``Trainer.run_cycle`` as ``armrl train`` calls it (a progress callback every 2000
control steps) after one warm-up cycle, and prints the best of three cycles in agent
steps per second as one JSON line.  Run it alternately for each tree, each in its own
process, so that a load spike hits both alike::

    git worktree add /tmp/old 9b58966
    for round in 1 2 3 4; do for root in /tmp/old "$PWD"; do
      PYTHONPATH=$root python tools/compare_trees.py $root q-tor 32 30
    done; done

Arguments: the tree's root, the experiment, the lanes and the trials per lane and cycle.
The flat layout before issue 12 kept the trainer in ``armrl.experiment``.
"""

from __future__ import annotations

import json
import sys
import time

import armrl


def main() -> None:
    root, experiment, lanes, trials = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    try:
        from armrl.train.presets import preset
        from armrl.train.trainer import Trainer
    except ImportError:  # the flat layout
        from armrl.experiment import Trainer, preset
    if not armrl.__file__.startswith(root):
        sys.exit(f"armrl comes from {armrl.__file__}, not from {root}: set PYTHONPATH")
    trainer = Trainer(preset(experiment, seeds=lanes, trials=int(trials)))
    trainer.run_cycle(lambda trials, successes: None, 2000)  # warm-up: kernels loaded
    best = 0.0
    for _ in range(3):
        before, start = trainer.total_steps, time.perf_counter()
        trainer.run_cycle(lambda trials, successes: None, 2000)
        best = max(best, (trainer.total_steps - before) / (time.perf_counter() - start))
    print(json.dumps({"root": root, "experiment": experiment, "lanes": lanes, "rate": best}))


if __name__ == "__main__":
    main()
