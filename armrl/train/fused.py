"""The training and evaluation loops compiled whole: the fast path of
:meth:`armrl.train.trainer.Trainer.run_cycle` and :func:`armrl.train.trainer.evaluate`.

The loop of :func:`armrl.train.loop.step_loop` makes, per control step, a dozen
calls from Python (observation, act, step, learn, tally, restarts), each a numba
kernel or a numpy operation whose call overhead (1-20 microseconds) exceeds the
work it does for a few lanes.  Here one kernel call runs every lane for many
control steps.  Each step is the same sequence on the same arrays with the same
per-lane kernels (:func:`armrl.learn.ahc.act_lane`, :func:`armrl.learn.tiles.tile_lane`,
:func:`armrl.sim.step.step_lanes`, ...), so the results are bit for bit those of the
Python loop (``tests/test_fused.py``):

1. every active lane observes, codes its state and acts;
2. the active lanes' actions are checked (``ValueError`` on NaN or infinity) and
   the active lanes take one control step;
3. every active lane learns from the transition (training only), tallies it,
   stops when it has done its trials, and otherwise, at the end of a trial, moves
   to its next pre-drawn start (training adds the critic's value there to
   ``v_start``).

The kernels allocate nothing (:func:`run_lanes` hands them their scratch arrays) and
are compiled without numba's reference counting (``_nrt=False``): with it, the
atomic increments and decrements of array references passed between the inlined
per-lane functions took a third of the time (``perf``; see ``docs/performance.md``).

Lanes that have finished their trials are neither simulated nor acted for.  An
``on_step`` callback is called every ``every`` control steps: each lane has a budget
of steps until the next call (``left``), and the kernel runs the lanes one after the
other, each until its budget is used up (lane-major order: lanes are independent, so
the order changes nothing but the cache, where one lane's weights stay).  At each
call every lane has taken exactly as many steps as in lockstep, so the callback sees
the batch (totals, and any lane's angles, step and final state) as the Python loop
shows it (on one thread; on several, the pieces of lanes run on without waiting at a
call, and only its totals are lockstep's: :func:`run_lanes`).  Calls fewer than
:data:`LANE_MAJOR_STEPS` steps apart (a live view that records step by step) run the
lanes in lockstep instead, which saves the per-lane set-up; without a callback the
budget is unlimited on one thread.  A lane also stops when it has
done its trials, or when it needs a new start and has used up its block of starts:
those are drawn by numpy generators, so :meth:`armrl.sim.starts.StartSampler.reset` refills
the block (once per 64 trials of a lane) and :func:`run_lanes` calls the kernel again: on
the thread that runs the lanes, one refill at a time, while the other threads' kernels run.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from armrl.jit import cached, kernel
from armrl.learn import ahc, qlearning
from armrl.learn.ahc import AHCAgent
from armrl.learn.qlearning import QAgent
from armrl.learn.tiles import tile_lane
from armrl.sim import BatchSim, StartSampler
from armrl.sim.step import (
    StepOutputs,
    Workspace,
    check_actions,
    goal_offset,
    step_lanes,
    step_outputs,
    workspace,
)
from armrl.sim.threads import lane_ranges, resolve, run_all
from armrl.train.loop import SUCCESSES, next_call, observe, tally_lane

# between on_step calls this many control steps apart or more, the lanes run one after
# the other (lane-major); closer calls (a live view's, step by step) run them in lockstep
LANE_MAJOR_STEPS = 2
# lanes per thread below which run_lanes keeps them on fewer threads (armrl.sim.threads),
# and the chunk of steps (between on_step calls) below which it keeps one thread: the
# hand-over to the pool, about 20 microseconds, would cost more than it saves
MIN_LANES_PER_THREAD = 4
THREAD_CHUNK_STEPS = 64
# without on_step, lanes over threads run in chunks of this many steps a piece, so that at
# the end no thread waits long for another's last piece
PIECE_STEPS = 2000
# pieces of lanes per thread: a lane's trials take unequal time, so threads that take
# the next piece as they finish one wait less for the slowest (docs/performance.md)
PIECES_PER_THREAD = 4


class LoopState(NamedTuple):
    """The loop's own arrays (see :func:`run_lanes`), shared with the caller."""

    active: np.ndarray  # (B,) bool: lanes still running; cleared as lanes finish
    pending: np.ndarray  # (B,) bool: lanes waiting for a new block of starts
    trials: np.ndarray  # (B,) int64: trials ended
    counts: np.ndarray  # (B, 7) float64: the cycle counters (tally_lane)
    v_start: np.ndarray  # (B,): sums of the value at each new start (training)
    target: int  # trials per lane
    starts: np.ndarray  # (B, block, n): the pre-drawn starts
    pos: np.ndarray  # (B,) int64: each lane's next unused start
    end_q: np.ndarray  # (B, n): the state each lane's last trial ended in


class Scratch(NamedTuple):
    """What the kernels would otherwise allocate."""

    x: np.ndarray  # (B, 2n) observations, or (B, 2n + 2) with the tip inputs
    action: np.ndarray  # (B, n): the simulator's actions
    ws: Workspace
    out: StepOutputs
    running: np.ndarray  # (B,) bool: the lanes being stepped


@kernel(inline="always")
def _start_group(running, active, pending, left, first, last):  # pragma: no cover
    """Mark the lanes ``first..last - 1`` that step now (active, not waiting for starts,
    steps left in this chunk) in ``running``; True if there is one."""
    some = False
    for b in range(first, last):
        running[b] = active[b] and not pending[b] and left[b] > 0
        some = some or running[b]
    return some


@kernel(inline="always")
def _group_views(q, dq, steps, action, running, out, first, last):  # pragma: no cover
    """Views of lanes ``first..last - 1`` of the arrays :func:`armrl.sim.step.step_lanes`
    loops over, so that it scans only those lanes."""
    views = (q[first:last], dq[first:last], steps[first:last], action[first:last])
    outs = StepOutputs(
        out.reward[first:last],
        out.event[first:last],
        out.terminated[first:last],
        out.truncated[first:last],
        out.hit_joint[first:last],
        out.hit_obstacle[first:last],
    )
    return views, running[first:last], outs


@kernel(inline="always")
def _to_go(active, left, lo, hi):  # pragma: no cover
    """The number of active lanes ``lo..hi - 1`` with steps left in this chunk."""
    count = 0
    for b in range(lo, hi):
        if active[b] and left[b] > 0:
            count += 1
    return count


@kernel(inline="always")
def _observe(q, dq, b, x, sim, fr):  # pragma: no cover
    """``x[b] = [q_1, dq_1, q_2, dq_2, ...]``, followed by the tip's offset from the
    destination if ``x`` has room for it (``fr``: scratch frames):
    :meth:`armrl.sim.batch.BatchSim.observation`."""
    n = q.shape[1]
    for j in range(n):
        x[b, 2 * j] = q[b, j]
        x[b, 2 * j + 1] = dq[b, j]
    if x.shape[1] > 2 * n:
        x[b, 2 * n], x[b, 2 * n + 1] = goal_offset(sim.step.body, sim.step.params, q[b], fr)


@kernel(inline="always")
def _end_step(b, done, out, loop, q, dq, steps):  # pragma: no cover
    """Tally lane ``b``'s step, keep the state in which its trial ended (``end_q``), retire
    the lane after its last trial, restart it after the end of a trial; True if it was
    put at a new start (``pending`` set instead when its block of starts is used up)."""
    active, pending, trials, counts = loop.active, loop.pending, loop.trials, loop.counts
    starts, pos, end_q = loop.starts, loop.pos, loop.end_q
    tally_lane(b, out.event[b], out.reward[b], done, trials, counts)
    if done:
        for j in range(q.shape[1]):
            end_q[b, j] = q[b, j]
    if trials[b] >= loop.target:
        active[b] = False
        return False
    if not done:
        return False
    if pos[b] >= starts.shape[1]:
        pending[b] = True
        return False
    for j in range(q.shape[1]):  # StartSampler.reset and BatchSim.set_state
        q[b, j] = starts[b, pos[b], j]
        dq[b, j] = 0.0
    steps[b] = 0
    pos[b] += 1
    return True


@kernel(inline="always")
def _steps(
    sim, coder, lanes, loop, scratch, learn, greedy, lane_major, left, lo, hi, act, update, value
):  # pragma: no cover
    """The loop of both learners, inlined into :func:`ahc_steps` and :func:`q_steps`:
    control steps of every active lane of ``lo..hi - 1``, each for at most ``left[b]``
    (the lanes outside are not touched: a thread of their own may run them).

    ``act(lanes, b, greedy, action)``, ``update(lanes, b, reward, terminal, done)`` and
    ``value(lanes, idx, b)`` are the learner's per-lane kernels (``act_lane``,
    ``learn_lane`` and ``value_lane`` of :mod:`armrl.learn.ahc` or :mod:`armrl.learn.qlearning`),
    acting at the cells in ``lanes.idx`` and learning towards those in ``lanes.idx_next``.

    ``sim`` is :meth:`armrl.sim.BatchSim.arrays`, ``coder``
    :meth:`armrl.learn.tiles.TileCoder.coding`, ``lanes`` the learner's ``lanes``, ``loop``
    a :class:`LoopState` and ``scratch`` a :class:`Scratch`.  ``learn``: train (else only
    act, with ``greedy`` actions if asked).  ``left`` ``(B,)``: the steps each lane has
    left in the current chunk, counted down.  A lane goes on until it has done its
    trials, used up ``left[b]`` or needs new starts (``pending``).  ``lane_major``: run
    each lane in turn as far as it goes, which keeps its weights in the cache; else all
    lanes in lockstep.  Lanes are independent, so the order changes no result, and at
    the end every lane stands where lockstep would have put it.  Returns the number of
    active lanes with steps left (those waiting for new starts).
    """
    q, dq, steps = sim.q, sim.dq, sim.steps
    active, pending, v_start = loop.active, loop.pending, loop.v_start
    x, action, ws, out, running = scratch
    terminated, truncated = out.terminated, out.truncated
    for group in range(hi - lo if lane_major else 1):
        first, last = (lo + group, lo + group + 1) if lane_major else (lo, hi)
        (qv, dqv, sv, av), rv, outv = _group_views(q, dq, steps, action, running, out, first, last)
        more = _start_group(running, active, pending, left, first, last)
        while more:
            for b in range(first, last):
                if running[b]:
                    _observe(q, dq, b, x, sim, ws.fr)
                    tile_lane(x, b, coder, lanes.idx)
                    act(lanes, b, greedy, action)
            check_actions(av, rv)
            step_lanes(qv, dqv, sv, av, rv, sim.step, ws, outv)
            more = False
            for b in range(first, last):
                if not running[b]:
                    continue
                done = terminated[b] or truncated[b]
                if learn:
                    _observe(q, dq, b, x, sim, ws.fr)
                    tile_lane(x, b, coder, lanes.idx_next)
                    update(lanes, b, out.reward[b], terminated[b], done)
                if _end_step(b, done, out, loop, q, dq, steps) and learn:
                    _observe(q, dq, b, x, sim, ws.fr)
                    tile_lane(x, b, coder, lanes.idx)
                    v_start[b] += value(lanes, lanes.idx, b)
                left[b] -= 1
                running[b] = active[b] and not pending[b] and left[b] > 0
                more = more or running[b]
    return _to_go(active, left, lo, hi)


# One entry point per learner, each passing its per-lane kernels into the inlined
# skeleton: numba then inlines them too.  Resolving them by the lanes' type instead, as
# armrl.learn.base does for the batch kernels, leaves them as calls (measured 3-5 % slower:
# docs/performance.md); inlining such overloads made numba 0.68 miscompile this loop.
@kernel(_nrt=False, nogil=True)
def ahc_steps(
    sim, coder, lanes, loop, scratch, learn, greedy, lane_major, left, lo, hi
):  # pragma: no cover
    """:func:`_steps` with AHC learners: the actor's Gaussian actions, the TD error (Eq. 1)
    and the critic's and actor's updates with eligibilities (Eq. 2-4), by
    :func:`armrl.learn.ahc.act_lane` and :func:`armrl.learn.ahc.learn_lane`; the
    simulator's step with Eq. 7 for position control (:func:`armrl.sim.step.step_lanes`)."""
    return _steps(
        sim, coder, lanes, loop, scratch, learn, greedy, lane_major, left, lo, hi,
        ahc.act_lane, ahc.learn_lane, ahc.value_lane,
    )  # fmt: skip


@kernel(_nrt=False, nogil=True)
def q_steps(
    sim, coder, lanes, loop, scratch, learn, greedy, lane_major, left, lo, hi
):  # pragma: no cover
    """:func:`_steps` with Q learners: Boltzmann actions (Eq. 6) and the Q-learning update
    (Eq. 5) with its queue of eligibilities, by :func:`armrl.learn.qlearning.act_lane` and
    :func:`armrl.learn.qlearning.learn_lane`."""
    return _steps(
        sim, coder, lanes, loop, scratch, learn, greedy, lane_major, left, lo, hi,
        qlearning.act_lane, qlearning.learn_lane, qlearning.value_lane,
    )  # fmt: skip


class _Pieces:
    """Pieces of lanes run chunk by chunk on threads that do not wait for each other (the
    path of :func:`run_lanes` with lanes over threads).  A thread that has run a piece's
    chunk takes the free piece furthest behind, so the pieces keep about in step and no
    thread waits at a chunk's end for another's last piece.  ``on_step`` hears the totals
    after chunk ``m``, summed over the pieces' own (those lockstep has after ``m`` chunks),
    once every piece has run it or ended; it is called on the caller's thread only (the
    one that made this object), after its own chunks and at the end (:meth:`tell`), so
    no pool thread runs it or waits for it.

    Parameters
    ----------
    ranges
        The pieces' ``(lo, hi)`` lanes.
    chunks
        For each piece, a call that runs its lanes to the end of their chunk.
    chunk
        Control steps of a chunk.
    left
        ``(B,)`` steps each lane has left in its chunk (reset for a piece after its chunk).
    loop
        The loop's arrays.
    on_step
        :func:`run_lanes`'s, or ``None``; it must answer ``None`` or ``chunk`` (but at the
        last call, whose answer is not heard).
    """

    def __init__(self, ranges, chunks, chunk: int, left, loop: LoopState, on_step) -> None:
        self.ranges, self.chunks, self.chunk, self.left = ranges, chunks, chunk, left
        self.loop, self.on_step = loop, on_step
        self.caller = threading.get_ident()
        self.lock = threading.Lock()
        self.busy = [False] * len(ranges)
        self.ended = [False] * len(ranges)
        self.totals: list[list[tuple[int, int]]] = [[] for _ in ranges]  # after each chunk
        self.heard = 0  # chunks whose end is due to be told
        self.due: list[tuple[int, int, bool]] = []  # calls to make: trials, successes, last
        self.stopped = False  # an exception on one thread: the others stop after their chunk

    def work(self) -> None:
        """One thread's share: chunks of free pieces, until none is left to take."""
        loop = self.loop
        try:
            while (k := self._take()) is not None:
                lo, hi = self.ranges[k]
                self.chunks[k]()
                total = (int(loop.trials[lo:hi].sum()), int(loop.counts[lo:hi, SUCCESSES].sum()))
                self.left[lo:hi] = self.chunk
                with self.lock:
                    self.busy[k], self.ended[k] = False, not loop.active[lo:hi].any()
                    self.totals[k].append(total)
                    self._queue()
                if threading.get_ident() == self.caller:
                    self.tell()
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Let no thread take another chunk (after an exception)."""
        with self.lock:
            self.stopped = True

    def _take(self) -> int | None:
        """The free piece with the fewest chunks run, marked busy, preferring one that is
        not beside a busy piece (neighbouring pieces' lanes share cache lines of the
        per-lane arrays, written at every step); ``None`` if every piece has ended or is
        taken by another thread (the threads left then outnumber them)."""
        with self.lock:
            pairs = enumerate(zip(self.busy, self.ended, strict=True))
            free = [k for k, (busy, ended) in pairs if not (busy or ended)]
            if self.stopped or not free:
                return None
            near = {j + d for j, busy in enumerate(self.busy) if busy for d in (-1, 1)}
            k = min(free, key=lambda j: (len(self.totals[j]), j in near, j))
            self.busy[k] = True
            return k

    def _queue(self) -> None:
        """Queue a call for each chunk that every piece has now run or ended in, in order
        (under the lock)."""
        runs = [len(t) for t in self.totals]
        while self.heard < max(runs) and all(
            r > self.heard or e for r, e in zip(runs, self.ended, strict=True)
        ):
            last = [t[min(self.heard, len(t) - 1)] for t in self.totals]  # an ended piece's last
            self.heard += 1
            final = all(self.ended) and self.heard == max(runs)
            self.due.append((sum(t for t, _ in last), sum(s for _, s in last), final))

    def tell(self) -> None:
        """Make the calls of ``on_step`` that are due (on the caller's thread)."""
        while self.on_step is not None:
            with self.lock:
                if self.stopped or not self.due:
                    return
                trials, successes, final = self.due.pop(0)
            answer = self.on_step(trials, successes)
            if not final and next_call(answer, self.chunk) != self.chunk:
                raise ValueError(
                    f"on_step answered {answer!r}, but with the lanes over threads it is called "
                    f"every {self.chunk} steps (every < {THREAD_CHUNK_STEPS} keeps one thread)"
                )


def _scratch(sim: BatchSim, inputs: int) -> Scratch:
    """Fresh :class:`Scratch` for a batch whose learners take ``inputs`` inputs."""
    b, n = sim.batch, sim.n
    return Scratch(
        np.empty((b, inputs)),
        np.zeros((b, n)),
        workspace(n),
        step_outputs(b),
        np.zeros(b, dtype=bool),
    )


def _thread_args(args: tuple, batch: BatchSim) -> tuple:
    """``args`` of the kernels for another thread: a :class:`Scratch` of its own, and for
    Q learners their own scratch rows; the simulator's, learners' and loop's arrays are
    per lane, so threads on other lanes share them.  The scratch is per lane too, but its
    flags (``running``, ``out.terminated``, ...) are a byte a lane, so the lanes of both
    threads would share one cache line written at every step: shared, they made two
    threads 1.3x one instead of 1.7x (docs/performance.md)."""
    sim, coder, lanes, loop, scratch = args
    if isinstance(lanes, qlearning.QLanes):
        lanes = lanes._replace(row=np.empty_like(lanes.row), prob=np.empty_like(lanes.prob))
    return sim, coder, lanes, loop, _scratch(batch, scratch.x.shape[1])


def supported(sim: BatchSim, agent) -> bool:
    """Whether :func:`run_lanes` can run this simulator and agent (the numba backend and
    armrl's own learners); otherwise use :func:`armrl.train.loop.step_loop`."""
    return sim.stepper is not None and type(agent) in (AHCAgent, QAgent)


def compiled(kind: str) -> bool:
    """Whether the kernel of the learner ``kind`` (``"ahc"`` or ``"q"``, an agent's ``kind``)
    is in numba's cache (:func:`armrl.jit.cached`): if not, the first :func:`run_lanes` call
    with such an agent compiles it, which takes seconds."""
    return cached({"ahc": ahc_steps, "q": q_steps}[kind])


def run_lanes(
    sim: BatchSim,
    sampler: StartSampler,
    agent: AHCAgent | QAgent,
    active: np.ndarray,
    trials: np.ndarray,
    counts: np.ndarray,
    target: int,
    v_start: np.ndarray | None = None,
    greedy: bool = False,
    on_step: Callable[[int, int], None] | None = None,
    every: int = 1,
) -> None:
    """Run the active lanes until each has ended ``target`` trials, in place.

    The lanes must stand at their trials' starts.  The same results as
    :func:`armrl.train.loop.step_loop` with the same arguments, and ``on_step`` hears
    the same totals (see the module docstring), on one thread in one kernel call per
    block of starts or, with ``on_step``, per ``every`` steps.  On more than one thread
    of ``sim.threads`` the lanes split into :data:`PIECES_PER_THREAD` pieces per thread
    (:data:`MIN_LANES_PER_THREAD` lanes at least a piece), each run in chunks of ``every``
    steps (:data:`PIECE_STEPS` without ``on_step``) by whichever thread is free, which
    also refills the piece's starts: no thread waits for another's pieces at a chunk's
    end (:class:`_Pieces`).  ``on_step`` is then called on this thread, between its own
    chunks and at the end, with the totals of each chunk in order, while other pieces may
    be further on (the lanes' arrays are not as lockstep shows them at the call); it must
    answer ``None`` or ``every`` (the last call's answer is not heard, as in
    :func:`~armrl.train.loop.step_loop`).  With ``every`` under
    :data:`THREAD_CHUNK_STEPS` (a live view's calls) every call sees the lanes as
    lockstep shows them: its chunks run on one thread, and those of
    :data:`THREAD_CHUNK_STEPS` steps or more that it asks for by its answer on all, which
    wait for each other at the call.  The results are the same for any split, unless a
    lane's action is not finite or ``on_step`` raises: the exception stops its piece, the
    others stop at their chunk's end, no call follows it, and it is raised here.

    Parameters
    ----------
    sim, sampler, agent
        The batch, its start sampler and the learners (:func:`supported`).
    active
        ``(B,)`` bool: lanes still running; cleared as lanes finish.
    trials, counts
        ``(B,)`` int64 trials ended and ``(B, 7)`` float64 counters (:func:`tally_lane`).
    target
        Trials per lane.
    v_start
        ``(B,)`` float64 sums of the critic's value at each new start: train (learn);
        ``None``: only act.
    greedy
        Act greedily (when not training).
    on_step
        Called with the totals of trials and successes after every ``every`` control
        steps and after the last one.  If it returns a positive integer ``k``, the next
        call comes after ``k`` steps instead (a live view asks for 1 while it records);
        on threads with ``every`` of :data:`THREAD_CHUNK_STEPS` or more, such an answer
        is refused (``ValueError``).
    every
        Control steps between calls of ``on_step`` (1: every step).
    """
    learn = v_start is not None
    if v_start is None:
        v_start = np.zeros(sim.batch)
    if not active.any():
        return
    pending = np.zeros(sim.batch, dtype=bool)
    starts, pos = sampler.buffers()
    loop = LoopState(active, pending, trials, counts, v_start, int(target), starts, pos, sim.end_q)
    steps = ahc_steps if isinstance(agent, AHCAgent) else q_steps
    args = (sim.arrays(), agent.coder.coding(), agent.lanes, loop, _scratch(sim, agent.coder.dim))
    split = lane_ranges(sim.batch, sim.threads, MIN_LANES_PER_THREAD, PIECES_PER_THREAD)
    workers = min(resolve(sim.threads), len(split))
    per_piece = [args] + [_thread_args(args, sim) for _ in split[1:]]
    chunk = max(int(every), 1) if on_step is not None else np.iinfo(np.int64).max
    left = np.full(sim.batch, chunk, dtype=np.int64)  # steps to the chunk's end, per lane
    refilling = threading.Lock()  # the sampler's reference checks share coal and Pinocchio data

    def piece(a: tuple, lo: int, hi: int, lane_major: bool) -> None:
        """Lanes ``lo..hi - 1`` to the chunk's end, refilling their starts between calls
        (while other threads' kernels run on): each lane's starts and ``v_start`` sums come
        in the order they would on one thread."""
        while True:
            to_go = steps(*a, learn, greedy, lane_major, left, lo, hi)
            waiting = lo + np.flatnonzero(pending[lo:hi])
            if waiting.size:
                with refilling:
                    pending[waiting] = False
                    sampler.reset(waiting)
                    if learn:  # other lanes' values are computed mid-step too, and unused
                        v_start[waiting] += agent.value(observe(sim, agent))[waiting]
            if not to_go:  # no lane left that waited for new starts
                return

    if workers > 1 and chunk >= THREAD_CHUNK_STEPS:  # the pieces run on, each at its pace
        if on_step is None:
            chunk = PIECE_STEPS
            left[:] = chunk
        chunks = [
            functools.partial(piece, a, lo, hi, True)
            for a, (lo, hi) in zip(per_piece, split, strict=True)
        ]
        pieces = _Pieces(split, chunks, chunk, left, loop, on_step)
        try:
            run_all([pieces.work] * workers, workers)
        except BaseException:  # raised here while waiting (Ctrl-C): the others stop too
            pieces.stop()
            raise
        pieces.tell()  # the calls due after the caller's last chunk
        return
    while True:
        lane_major = chunk >= LANE_MAJOR_STEPS
        # short chunks (a live view recording step by step) stay on one thread
        ranges = split if chunk >= THREAD_CHUNK_STEPS else [(0, sim.batch)]
        calls = [
            functools.partial(piece, a, lo, hi, lane_major)
            for a, (lo, hi) in zip(per_piece, ranges, strict=False)
        ]
        run_all(calls, workers)
        finished = not active.any()  # else the chunk is over
        if on_step is not None:
            chunk = next_call(on_step(int(trials.sum()), int(counts[:, SUCCESSES].sum())), every)
            left[:] = chunk
        if finished:
            return
