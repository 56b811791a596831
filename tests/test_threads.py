"""Lanes split over threads give bit for bit the results of one thread."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from armrl.model.scene import load_scene
from armrl.sim import BatchSim, StartSampler, planar
from armrl.sim.threads import capped, cores, lane_ranges, resolve, run_all
from armrl.train.presets import preset
from armrl.train.trainer import Trainer, evaluate


def test_lane_ranges_cover_the_batch_and_spare_small_ones():
    assert lane_ranges(1, 8, 4) == [(0, 1)]  # one lane never pays for threads
    assert lane_ranges(7, 2, 4) == [(0, 7)]  # under 2 x min_lanes: one thread
    assert lane_ranges(8, 2, 4) == [(0, 4), (4, 8)]
    assert lane_ranges(33, 3, 4) == [(0, 11), (11, 22), (22, 33)]
    assert lane_ranges(32, 1, 4) == [(0, 32)]
    assert len(lane_ranges(4096, 0, 4)) == cores() == resolve(0)
    # pieces: up to per_thread a thread, still min_lanes at least each
    assert lane_ranges(32, 2, 4, per_thread=4) == [(k, k + 4) for k in range(0, 32, 4)]
    assert lane_ranges(12, 2, 4, per_thread=4) == [(0, 4), (4, 8), (8, 12)]
    assert lane_ranges(7, 2, 4, per_thread=4) == [(0, 7)]
    with pytest.raises(ValueError, match="threads"):
        resolve(-1)


def test_run_all_returns_in_order_and_raises_after_all_ended():
    assert run_all([lambda k=k: k * k for k in range(5)]) == [0, 1, 4, 9, 16]
    ended = []

    def fails():
        raise RuntimeError("boom")

    def slow():
        ended.append(1)
        return 1

    with pytest.raises(RuntimeError, match="boom"):
        run_all([fails, slow, slow])
    assert ended == [1, 1]
    # fewer workers than calls: each takes the next call as it finishes one
    assert run_all([lambda k=k: k + 1 for k in range(9)], workers=2) == list(range(1, 10))
    ended.clear()
    with pytest.raises(RuntimeError, match="boom"):
        run_all([slow, fails, slow, slow, slow], workers=2)
    assert ended == [1, 1, 1, 1]
    assert run_all([lambda: threading.get_ident()] * 3, workers=1) == [threading.get_ident()] * 3


def _train(experiment: str, threads: int, lanes: int = 12):
    config = preset(experiment, seeds=lanes, trials=60, cycles=3, threads=threads)
    trainer = Trainer(config)
    trainer.run_cycle()
    heard = []  # chunks of 100 steps: 3 pieces on threads that do not wait for each other
    trainer.run_cycle(lambda trials, successes: heard.append((trials, successes)), 100)
    trainer.run_cycle(lambda trials, successes: None, 1)  # lockstep, as a live view records
    return trainer, heard


@pytest.mark.parametrize("experiment", ["ahc-tor", "q-pos"])
def test_training_and_evaluation_are_the_same_on_any_number_of_threads(experiment):
    one, heard = _train(experiment, threads=1)
    assert len(heard) > 5  # the last call hears the second cycle's totals
    assert heard[-1] == (12 * 60, sum(row["successes"] for row in one.rows[12:24]))
    for threads in (2, 3):
        other, other_heard = _train(experiment, threads)
        assert other.sim.threads == threads
        assert other.rows == one.rows
        assert other_heard == heard  # the totals lockstep has after every 100 steps
        for key, value in one.agent.state().items():
            np.testing.assert_array_equal(other.agent.state()[key], value, err_msg=key)
        np.testing.assert_array_equal(other.sim.q, one.sim.q)
    scene = load_scene()
    results = [
        evaluate(scene, t.agent, t.config.control, 40, greedy=g, threads=k)
        for t, k in ((one, 1), (other, 3))
        for g in (True, False)
    ]
    for key in results[0]:
        np.testing.assert_array_equal(results[0][key], results[2][key])
        np.testing.assert_array_equal(results[1][key], results[3][key])


@pytest.mark.parametrize("mode", ["torque", "position"])
def test_batch_steps_are_the_same_on_any_number_of_threads(mode, monkeypatch):
    monkeypatch.setattr(planar, "MIN_LANES_PER_THREAD", 32)  # 160 lanes in up to 5 pieces
    scene = load_scene()
    sims = [BatchSim(scene, 160, mode, threads=k) for k in (1, 2, 5)]
    rng = np.random.default_rng(0)
    for sim in sims:
        StartSampler(sim, [np.random.default_rng(b) for b in range(160)]).reset(np.arange(160))
    bound = 8.0 if mode == "torque" else 0.8
    for step in range(30):
        action = rng.uniform(-bound, bound, (160, 2))
        active = rng.random(160) < 0.8 if step % 3 else None
        results = [sim.step(action, active) for sim in sims]
        for sim, result in zip(sims[1:], results[1:], strict=True):
            np.testing.assert_array_equal(sim.q, sims[0].q)
            np.testing.assert_array_equal(sim.dq, sims[0].dq)
            for a, b in zip(vars(result).values(), vars(results[0]).values(), strict=True):
                np.testing.assert_array_equal(a, b)
    before = [sim.q.copy() for sim in sims]
    bad = np.zeros((160, 2))
    bad[150, 1] = np.nan  # in the last thread's lanes: nothing moves in any
    for sim, q in zip(sims, before, strict=True):
        with pytest.raises(ValueError, match="NaN"):
            sim.step(bad)
        np.testing.assert_array_equal(sim.q, q)


def test_a_step_splits_its_lanes_only_from_twice_the_minimum(monkeypatch):
    """A control step is too short to share below MIN_LANES_PER_THREAD lanes a thread."""
    scene = load_scene()
    calls = []
    real = planar.run_all
    monkeypatch.setattr(planar, "run_all", lambda c: calls.append(len(c)) or real(c))
    small = 2 * planar.MIN_LANES_PER_THREAD - 1
    for batch, pieces in ((small, []), (small + 1, [2])):
        calls.clear()
        sim = BatchSim(scene, batch, threads=2)
        StartSampler(sim, [np.random.default_rng(b) for b in range(batch)]).reset(np.arange(batch))
        sim.step(np.zeros((batch, 2)))
        assert calls == pieces


def test_a_cap_holds_within_its_block_only():
    """A sweep's worker caps its threads at its share of the cores (armrl.tools.sweep)."""
    scene = load_scene()
    with capped(1):
        assert resolve(0) == 1 == BatchSim(scene, 64, threads=0).threads
        with capped(3):
            assert resolve(8) == 1  # the least cap holds
        assert resolve(8) == 1
    with capped(3):
        assert resolve(8) == 3 and resolve(2) == 2
    assert resolve(0) == cores() and resolve(5) == 5


def test_threads_that_do_not_wait_hear_one_answer_and_stop_on_an_error():
    """On threads the pieces run on between calls: the calls come on the caller's thread,
    an answer that asks for another spacing is refused (but the last call's, unheard as in
    step_loop), and an exception from the callback ends the cycle on every thread, with
    no call after it, whichever call raises it."""

    def trainer() -> Trainer:
        return Trainer(preset("ahc-tor", seeds=12, trials=60, cycles=1, threads=2))

    with pytest.raises(ValueError, match="every 100 steps"):
        trainer().run_cycle(lambda trials, successes: 7, 100)
    callers = []

    def last_asks(trials: int, successes: int) -> int | None:
        callers.append(threading.get_ident())
        return 7 if trials == 12 * 60 else None

    done = trainer()
    done.run_cycle(last_asks, 100)
    assert done.cycle == 1 and set(callers) == {threading.get_ident()} and len(callers) > 5
    for stop_at in range(1, len(callers) + 1):
        calls: list[int] = []

        def interrupt(trials: int, successes: int, calls=calls, stop_at=stop_at) -> None:
            calls.append(trials)
            if len(calls) == stop_at:
                raise KeyboardInterrupt

        stopped = trainer()
        with pytest.raises(KeyboardInterrupt):
            stopped.run_cycle(interrupt, 100)
        assert len(calls) == stop_at and stopped.cycle == 0  # no call after the error's
