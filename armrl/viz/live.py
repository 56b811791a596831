"""The live view of a training run (``armrl train --view``).

:class:`TrainingView` streams one lane of a :class:`~armrl.train.trainer.Trainer`
to a :class:`~armrl.viz.viewer.Viewer` through the ``on_step`` callback of
:meth:`~armrl.train.trainer.Trainer.run_cycle`: when a frame is due it records one
whole trial step by step and draws it.  Its callback answers how many control steps
it wants to skip before the next call (1 while recording); a training loop that
honours the answer runs at full speed between frames.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from collections.abc import Callable

import numpy as np

from armrl.viz.server import DEFAULT_HOST, ViewerError
from armrl.viz.viewer import Viewer


class _Stream:
    """Commands to the server without waiting for its answers (a ZeroMQ DEALER socket).

    The server's REP socket answers every command; :meth:`poll` collects the
    answers that have arrived, so the caller knows how far behind the server is
    (:attr:`pending`) and whether it stopped answering (:meth:`stuck`).
    """

    def __init__(self, zmq_url: str, hwm: int = 256) -> None:
        import zmq

        self._zmq = zmq
        self.sock = zmq.Context.instance().socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, hwm)
        self.sock.setsockopt(zmq.RCVHWM, hwm)
        self.sock.connect(zmq_url)
        self._sent: deque[float] = deque()

    @property
    def pending(self) -> int:
        """Commands sent and not answered yet."""
        return len(self._sent)

    def poll(self) -> None:
        """Collect the answers that have arrived."""
        zmq = self._zmq
        while self._sent:
            try:
                self.sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            self._sent.popleft()

    def stuck(self, timeout: float, now: float) -> bool:
        """Whether the oldest unanswered command is older than ``timeout`` seconds."""
        return bool(self._sent) and now - self._sent[0] > timeout

    def send(self, messages: list[tuple[bytes, bytes, bytes]], now: float) -> None:
        """Queue commands ``(type, path, packed)``; raises :class:`ViewerError` when full."""
        zmq = self._zmq
        for cmd, path, data in messages:
            try:
                self.sock.send_multipart([b"", cmd, path, data], zmq.NOBLOCK)
            except zmq.Again:
                raise ViewerError("the meshcat server does not take commands") from None
            self._sent.append(now)

    def close(self) -> None:
        self.sock.close(linger=0)


_IDLE, _WAIT, _REC = 0, 1, 2  # TrainingView: between frames, waiting for a trial, recording
MAX_IDLE_STEPS = 1 << 14


class TrainingView:
    """Stream one lane of a training run to a :class:`Viewer`, throttled by wall clock.

    Between frames a control step costs one clock reading.  When a frame is due,
    the view records the lane from the start of its next trial (one small row copy
    per step) and, when that trial is over, draws it: the arm in the trial's last
    state and the end effector's path through the whole trial.  When trials last
    longer than a frame (slow training) or the lane waits for the others at the
    end of a cycle, the view draws the trial so far whenever a frame is due.

    Frames come at most ``fps`` times a second, and never so often that watching
    takes more than ``budget`` of the wall time (drawing, and the steps recorded
    one by one).  Frames are sent without waiting for the server; while the server
    is more than a few frames behind (a slow browser), frames are skipped.  If the
    server stops, or leaves a frame unanswered for ``timeout`` seconds, the view
    warns once and switches itself off; training goes on.

    ``on_step`` runs after the simulator has moved lanes whose trial ended to their
    next start; the state in which the trial ended (at the destination, in contact)
    is taken from the simulator's ``end_q``, so a trial is drawn to its last step.

    Parameters
    ----------
    viewer
        The :class:`Viewer` of the trainer's scene.
    sim
        The trainer's :class:`~armrl.sim.batch.BatchSim` (its ``q``, ``steps`` and ``end_q``
        are read in place, as :class:`~armrl.sim.batch.BatchSim` updates them).
    lane
        The lane to show.
    fps
        Most frames per second.
    budget
        Largest fraction of wall time spent watching.
    timeout
        Seconds the server may leave a frame unanswered.

    Attributes
    ----------
    frames
        Frames sent so far.
    skipped
        Frames skipped because the server was behind.
    draw_seconds
        Wall time spent drawing.
    enabled
        False once the view has switched itself off.
    """

    def __init__(
        self,
        viewer: Viewer,
        sim,
        lane: int = 0,
        fps: float = 25.0,
        budget: float = 0.02,
        timeout: float = 5.0,
    ) -> None:
        if not 0 <= lane < sim.batch:
            raise ValueError(f"lane must be in [0, {sim.batch}), got {lane}")
        if not fps > 0 or not 0 < budget <= 1:
            raise ValueError("fps must be > 0 and budget in (0, 1]")
        self.viewer, self.sim, self.lane = viewer, sim, lane
        self.period, self.budget, self.timeout = 1.0 / fps, budget, timeout
        self.frames = self.skipped = 0
        self.draw_seconds = 0.0
        self.enabled = True
        self._next = 0.0  # when the next frame is due
        self._mode, self._first, self._last, self._slow = _IDLE, 0, 0, False
        self._opened = 0.0  # when the current frame became due
        self._prev = None  # time of the previous step-by-step call
        self._step_seconds = 0.0  # wall time of a control step, measured step by step
        self._ask = 1  # control steps to ask for between frames (see callback)
        self._idle_at = None  # time of the previous call between frames
        self._idle_step = 0.0  # wall time of a control step between frames
        steps = sim.scene.config.sim.max_steps
        self._rec = np.zeros((steps + 1, sim.n))
        self._rec[:] = sim.q[lane]
        self._q, self._steps, self._row = sim.q, sim.steps, sim.q[lane]
        self._ends, self._end = sim.end_q, sim.end_q[lane]
        self._encoder = viewer.frame_encoder(steps + 1)
        self._encoder(sim.q[lane], self._rec[:1])  # compile and warm up before timing frames
        self._cost = 0.0  # smoothed wall time of a frame
        self._stream = _Stream(viewer.zmq_url)

    def callback(self, then: Callable[[int, int], None] | None = None) -> Callable[[int, int], int]:
        """An ``on_step(trials, successes)`` for :meth:`Trainer.run_cycle` (``every=1``),
        calling ``then`` (e.g. a progress line) first.

        It returns how many control steps from now it wants to be called again: 1
        while it records a trial; between frames, the steps left until the next frame
        is due, at the loop's pace measured between these calls.  A loop that
        honours the answer runs at full speed between frames; one that calls every
        step regardless works the same, at the cost of one clock reading per step.
        """
        clock, watch, pace = time.perf_counter, self._watch, self._pace

        def on_step(trials: int, successes: int) -> int:
            if then is not None:
                then(trials, successes)
            now = clock()
            if self._mode or now >= self._next:
                return watch()
            return pace(now)

        return on_step

    def _pace(self, now: float) -> int:
        """A call between frames: the steps to ask for, those left until the next frame is
        due at the pace of the steps since the previous call."""
        if self._idle_at is not None:
            self._idle_step = (now - self._idle_at) / self._ask
        self._idle_at = now
        if self._idle_step > 0:
            steps = min((self._next - now) / self._idle_step, MAX_IDLE_STEPS)  # inf: off
            self._ask = max(math.ceil(steps), 1)
        return self._ask

    def _watch(self) -> int:
        """A call while a frame is due: wait for a trial to start, record it step by
        step, draw it.  Returns the control steps until the next call wanted."""
        s = self._steps.item(self.lane)
        now = time.perf_counter()
        stepwise = self._mode != _IDLE and self._prev is not None  # one step since last call
        if self._mode == _IDLE:  # a frame is due from now
            self._mode, self._opened, self._last = _WAIT, now, s
            self._next = max(self._next, now)
        elif stepwise:
            dt, mean = now - self._prev, self._step_seconds
            self._step_seconds = 0.9 * mean + 0.1 * dt if mean else dt
        self._prev = now
        if self._mode == _WAIT:
            if stepwise and s == self._last and s:  # the lane waits for the others
                self._next = now + self.period
                return self._idle()
            self._last = s
            # a new trial, or none within a frame's time: record from here
            if s == 0 or now > self._next + self.period:
                self._record_from(s)
            return 1
        if stepwise and s == self._last and s:  # the lane has done its trials: show its last
            self._draw(self._row, self._first, s)
            return self._idle()
        if s < self._last:  # the trial is over (the lane stands at its next start)
            end = self._last + 1  # the step in which the trial ended
            self._rec[end] = self._end
            self._draw(self._end, self._first, end, now - self._opened)
            if self._slow and self.enabled and time.perf_counter() >= self._next:
                self._record_from(s)  # trials outlast frames: record the next one too
                self._opened = now
                return 1
            return self._idle()
        self._rec[s] = self._row
        self._last = s
        if now >= self._next + (0.0 if self._slow else self.period):
            self._slow = True  # the trial outlasts a frame: draw it so far
            self._draw(self._row, self._first, s, now - self._opened)
            self._opened = now
        return 1

    def follow(self, training: np.ndarray) -> int | None:
        """Before a cycle: keep showing the lane if it trains in it (``training``, ``(B,)``
        bool), else switch to the first lane that does and return it (``None``: no switch).
        A lane that has trained its budget of env steps sits the later cycles out."""
        if not self.enabled or training[self.lane] or not training.any():
            return None
        self.lane = int(np.flatnonzero(training)[0])
        self._row, self._end = self.sim.q[self.lane], self.sim.end_q[self.lane]
        self._rec[:] = self._row
        self._mode, self._prev = _IDLE, None
        return self.lane

    def _record_from(self, s: int) -> None:
        self._mode, self._first, self._last, self._slow = _REC, s, s, False
        self._rec[s] = self._row

    def _idle(self) -> int:
        """Back to waiting for the next frame: ask for a quarter of a frame's steps, at
        the pace measured while recording (:meth:`_pace` refines it)."""
        self._mode, self._prev, self._idle_at = _IDLE, None, None
        if self._step_seconds > 0:
            steps = 0.25 * self.period / self._step_seconds
            self._ask = int(min(max(steps, 1), MAX_IDLE_STEPS))
        return self._ask

    def frame(self) -> None:
        """Draw the lane's current state now (and schedule the next frame)."""
        s = self._steps.item(self.lane)
        first = self._first if self._mode == _REC and self._first <= s else s
        self._rec[s] = self._row
        self._draw(self._row, first, s)

    def _draw(self, q: np.ndarray, first: int, last: int, window: float = 0.0) -> None:
        """Send the arm at ``q`` and the path of recorded steps ``first..last``, unless the
        server is behind; ``window`` is the wall time spent recording for this frame."""
        start = time.perf_counter()
        try:
            if not self.viewer.alive():
                raise ViewerError("the meshcat server stopped")
            sim = self.sim
            if sim.q is not self._q or sim.steps is not self._steps or sim.end_q is not self._ends:
                raise ViewerError("the simulator replaced its state arrays")
            stream = self._stream
            stream.poll()
            if stream.stuck(self.timeout, start):
                raise ViewerError(f"the meshcat server did not answer for {self.timeout:g} s")
            if stream.pending > 2 * self._encoder.messages:
                self.skipped += 1
            else:
                stream.send(self._encoder(q, self._rec[first : last + 1]), start)
                self.frames += 1
        except Exception as exc:  # the viewer must never stop training
            self.disable(f"{exc}")
            return
        cost = time.perf_counter() - start
        self.draw_seconds += cost
        # a smoothed cost, so that one slow frame (the scheduler, a page fault) does not
        # blank the view for cost / budget seconds; at most a second between frames
        cost += window
        self._cost = cost if not self._cost else 0.8 * self._cost + 0.2 * cost
        self._next = start + min(max(self.period, self._cost / self.budget), 1.0)

    def disable(self, why: str) -> None:
        """Switch the view off with one warning and stop the server."""
        if not self.enabled:
            return
        self.close()
        warnings.warn(
            f"armrl viewer switched off: {why}; training goes on", RuntimeWarning, stacklevel=2
        )

    def close(self) -> None:
        """Stop streaming and stop the server."""
        self.enabled = False
        self._mode, self._next = _IDLE, math.inf
        self._stream.close()
        self.viewer.close()


def train_view(trainer, host: str = DEFAULT_HOST, port: int | None = None, **kwargs):
    """A :class:`TrainingView` of lane 0 of ``trainer``, its URL printed, or ``None``
    (with a warning) if the viewer cannot start; training should go on either way."""
    try:
        viewer = Viewer(trainer.scene, host=host, port=port)
    except (ViewerError, OSError, ImportError) as exc:
        warnings.warn(f"armrl viewer not started: {exc}", RuntimeWarning, stacklevel=2)
        return None
    print(f"viewer: {viewer.url}  (lane 0, live)", flush=True)
    return TrainingView(viewer, trainer.sim, **kwargs)
