"""Browser views of the arm with meshcat: live training, replays and static HTML pages.

:class:`Viewer` starts its own meshcat server and draws a :class:`~armrl.model.scene.Scene`:
the arm from the URDF's visual geometry (Pinocchio's
:class:`pinocchio.visualize.MeshcatVisualizer`, so any planar arm of any number of
links), the obstacles as cylinders and boxes, the destination as a sphere of the
goal tolerance's radius and the end effector's trail as line segments.

:class:`TrainingView` streams one lane of a :class:`~armrl.train.trainer.Trainer`
through the ``on_step`` callback of :meth:`~armrl.train.trainer.Trainer.run_cycle`
(``armrl train --view``): when a frame is due it records one whole trial step by
step and draws it.  Its callback answers how many control steps it wants to skip
before the next call (1 while recording); a training loop that honours the answer
runs at full speed between frames.  :func:`record_trials` and :meth:`Viewer.animate` turn
greedy trials of a saved run into a meshcat animation (``armrl view``), and
:meth:`Viewer.static_html` into a page that opens offline from disk.

meshcat 0.3.2's own server start (``meshcat.Visualizer()``) is not used, because,
as measured here,

* its web server listens on every interface (tornado's ``listen(port)``);
  armrl's listens on ``127.0.0.1`` unless another address is asked for, and its
  ZeroMQ command socket is always on ``127.0.0.1``;
* the server's stdout and stderr are pipes nobody reads, so it hangs for good
  after about 64 KiB of log; armrl's server sends its two address lines through
  a pipe, then points its stdout at ``/dev/null``, and its stderr goes to a
  temporary file (read back only if it fails to start);
* the server is orphaned when its client dies of SIGTERM.  armrl stops its
  servers on normal exit and on exceptions (``atexit`` and
  :func:`weakref.finalize`), on Ctrl-C (``KeyboardInterrupt`` unwinds to
  ``atexit``) and on SIGTERM and SIGHUP (handlers that stop the servers and then
  chain to the handlers they replaced); a server whose client dies of SIGKILL
  notices within half a second that its parent is gone and exits.

``Visualizer.close()`` (AttributeError in 0.3.2) and ``get_image()`` (blocks
forever without a browser) are not used.  Every request to the server has a
timeout, so a dead or stuck server raises :class:`ViewerError` instead of blocking.

The server runs as ``python -m armrl.viz.viewer --serve``.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import errno
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
import weakref
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_HOST = "127.0.0.1"
ARM_NODE = "arm"
SCENE_NODE = "scene"
OBSTACLE_VIEW_HEIGHT = 0.12
OBSTACLE_COLOR = 0x5B7290
GOAL_COLOR = 0x2ECC40
TRAIL_COLOR = 0x00E5FF
EVENT_COLORS = {
    "goal": 0x2ECC40,
    "collision": 0xFF2020,
    "joint_limit": 0xD040FF,
    "timeout": 0xFFFF40,
    "blowup": 0xFFFFFF,
}
START_TIMEOUT = 30.0
REQUEST_TIMEOUT = 5.0


class ViewerError(RuntimeError):
    """The meshcat server could not be started or stopped answering."""


# -- the server process --------------------------------------------------------------------------
def _url_host(host: str) -> str:
    if host in ("", "0.0.0.0", "::"):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def _serve(argv: Sequence[str] | None = None) -> None:
    """Run a meshcat server (the child process of :class:`Viewer`)."""
    parser = argparse.ArgumentParser(prog="python -m armrl.viz.viewer --serve")
    parser.add_argument("--serve", action="store_true")
    parser.add_argument("--host", default=DEFAULT_HOST)
    parser.add_argument("--port", type=int, default=None)
    parser.add_argument("--parent", type=int, default=None)
    args = parser.parse_args(argv)

    import tornado.ioloop
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen

            def bound(port, **kwargs):  # meshcat listens on every interface
                try:
                    return listen(port, address=args.host, **kwargs)
                except OSError as exc:
                    if exc.errno == errno.EADDRINUSE:
                        raise  # meshcat tries the next port
                    # anything else ends meshcat's search at once
                    raise RuntimeError(f"cannot listen on {args.host}:{port}: {exc}") from None

            app.listen = bound
            return app

    bridge = Bridge(host="127.0.0.1", port=args.port)  # ZeroMQ on the loopback only
    web_url = f"http://{_url_host(args.host)}:{bridge.fileserver_port}/static/"
    sys.stdout.write(f"zmq_url={bridge.zmq_url}\nweb_url={web_url}\n")
    sys.stdout.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # the client closes its end of the pipe now

    if args.parent is not None:

        def watch() -> None:
            if os.getppid() != args.parent:
                tornado.ioloop.IOLoop.current().stop()

        tornado.ioloop.PeriodicCallback(watch, 500).start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the client stops it
    bridge.run()


class _Server:
    """A meshcat server subprocess with its two URLs; :meth:`stop` ends it."""

    def __init__(self, host: str, port: int | None, timeout: float = START_TIMEOUT) -> None:
        cmd = [sys.executable, "-u", "-m", "armrl.viz.viewer", "--serve", "--host", host]
        if port is not None:
            cmd += ["--port", str(int(port))]
        cmd += ["--parent", str(os.getpid())]
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._log,
            env=env,
            start_new_session=True,  # Ctrl-C reaches the client, which stops the server
        )
        _register(self)
        try:
            lines = self._read_urls(timeout)
        except BaseException:
            self.stop()
            raise
        self.zmq_url = lines["zmq_url"]
        self.web_url = lines["web_url"]

    def _read_urls(self, timeout: float) -> dict[str, str]:
        fd = self.proc.stdout.fileno()
        buf, deadline = b"", time.monotonic() + timeout
        try:
            while buf.count(b"\n") < 2:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ViewerError(f"the meshcat server did not start within {timeout:g} s")
                ready, _, _ = select.select([fd], [], [], min(left, 0.5))
                if ready:
                    chunk = os.read(fd, 4096)
                    if not chunk:
                        self.proc.wait(timeout=5)
                        last = (self.log_tail().splitlines() or [""])[-1]
                        raise ViewerError(
                            f"the meshcat server exited with code {self.proc.returncode}: {last}"
                        )
                    buf += chunk
        finally:
            self.proc.stdout.close()
        out = {}
        for line in buf.decode("utf-8", "replace").splitlines():
            key, _, value = line.partition("=")
            out[key.strip()] = value.strip()
        if "zmq_url" not in out or "web_url" not in out:
            raise ViewerError(f"unexpected output of the meshcat server: {buf[:200]!r}")
        return out

    def log_tail(self, size: int = 600) -> str:
        """The end of the server's stderr."""
        try:
            self._log.seek(0, os.SEEK_END)
            end = self._log.tell()
            self._log.seek(max(0, end - size))
            return self._log.read().decode("utf-8", "replace").strip()
        except (OSError, ValueError):
            return ""

    @property
    def pid(self) -> int:
        """The server's process id."""
        return self.proc.pid

    def alive(self) -> bool:
        """Whether the server process is still running."""
        return self.proc.poll() is None

    def stop(self, timeout: float = 3.0) -> None:
        """End the server (SIGTERM, then SIGKILL) and reap it; safe to call twice."""
        _SERVERS.discard(self)
        proc = self.proc
        if proc.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGCONT):  # a stopped server needs SIGCONT
                try:
                    proc.send_signal(sig)
                except OSError:
                    pass
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout)
        try:
            self._log.close()
        except OSError:
            pass


_SERVERS: set[_Server] = set()
_INSTALLED = False


def _stop_all() -> None:
    for server in list(_SERVERS):
        try:
            server.stop()
        except Exception:  # at exit, stop as many as possible
            pass


def _on_signal(signum, frame, previous) -> None:
    _stop_all()
    if callable(previous):
        previous(signum, frame)
        return
    # the default action: restore it and deliver the signal again
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _register(server: _Server) -> None:
    """Track a server; install the exit handler once and the signal handlers where missing."""
    global _INSTALLED
    _SERVERS.add(server)
    if not _INSTALLED:
        _INSTALLED = True
        atexit.register(_stop_all)
    if threading.current_thread() is not threading.main_thread():
        return  # signal handlers can only be set from the main thread
    for sig in (signal.SIGTERM, signal.SIGHUP):
        previous = signal.getsignal(sig)
        if previous is signal.SIG_IGN or getattr(previous, "_armrl_viewer", False):
            continue  # ignored, or ours already (someone may have put theirs back since)

        def handler(signum, frame, previous=previous):
            _on_signal(signum, frame, previous)

        handler._armrl_viewer = True
        signal.signal(sig, handler)


# -- the client ----------------------------------------------------------------------------------
def _window(zmq_url: str, web_url: str, timeout: float):
    """A meshcat ``ViewerWindow`` on an existing server, with request timeouts."""
    import zmq
    from meshcat.visualizer import ViewerWindow

    class Window(ViewerWindow):
        def __init__(self) -> None:  # no server start, no print, no blocking request
            self.server_proc = None
            self.zmq_url, self.web_url = zmq_url, web_url
            self.timeout = timeout
            self.connect_zmq()

        def connect_zmq(self) -> None:
            sock = self.context.socket(zmq.REQ)
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.RCVTIMEO, int(self.timeout * 1000))
            sock.setsockopt(zmq.SNDTIMEO, int(self.timeout * 1000))
            sock.connect(self.zmq_url)
            self.zmq_socket = sock

        def set_timeout(self, seconds: float) -> None:
            self.timeout = seconds
            self.zmq_socket.setsockopt(zmq.RCVTIMEO, int(seconds * 1000))
            self.zmq_socket.setsockopt(zmq.SNDTIMEO, int(seconds * 1000))

        def close(self) -> None:
            self.zmq_socket.close(linger=0)

    return Window()


def _translation(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def _rot_z(angle: float) -> np.ndarray:
    t = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


_ROT_X90 = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)  # three.js cylinders run along y; this turns them onto z


def _segments(points: np.ndarray, z: float) -> np.ndarray:
    """Line-segment vertices ``(3, 2(k-1))`` (float32) of a polyline through ``points``."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        pts = np.repeat(pts[:1] if len(pts) else np.zeros((1, 2)), 2, axis=0)
    xyz = np.column_stack([pts, np.full(len(pts), z)])
    pairs = np.stack([xyz[:-1], xyz[1:]], axis=1).reshape(-1, 3)
    return np.ascontiguousarray(pairs.T, dtype=np.float32)


class _FrameEncoder:
    """The packed meshcat commands of one live frame: the moving links' transforms and
    the trail, as ``(type, path, msgpack bytes)``.

    The same bytes ``meshcat.Visualizer.set_transform`` and ``set_object`` would
    send, but packed by numpy into templates made once by meshcat's own packer
    (its pure-Python msgpack costs more than the rest of a frame).  The placements
    are Pinocchio's (``pin.updateGeometryPlacements``, scaled as
    ``MeshcatVisualizer.updatePlacements`` scales them); visuals fixed to the
    world are not sent again.
    """

    def __init__(self, viewer: Viewer, max_points: int) -> None:
        import meshcat.geometry as mg
        import pinocchio as pin
        import umsgpack
        from meshcat.commands import SetObject

        from armrl.sim.planar import PlanarModel, frames_batch

        arm = viewer.arm
        self.arm, self.z, self.pin = arm, arm.plane_z, pin
        # the trail's end-effector positions by the compiled planar chain (exact, see
        # armrl.sim.planar): a tenth of the cost of Arm.end_effector on a trial's states
        planar = PlanarModel.from_arm(arm)
        self._frames_batch, self._bodies = frames_batch, planar.pack_bodies()
        self._tip_joint, self._tip = planar.tip_joint, np.asarray(planar.tip, dtype=float)
        self._planar = np.empty((max_points, arm.n_joints, 5))
        self.model, self.data = arm.model, arm.model.createData()
        self.gmodel = arm.visual_model
        self.gdata = pin.GeometryData(self.gmodel)
        self.links = []
        for gid, g in enumerate(self.gmodel.geometryObjects):
            if g.parentJoint == 0:
                continue
            name = viewer.robot.getViewerNodeName(g, pin.GeometryType.VISUAL)
            path = viewer.vis[name].path.lower()
            head = umsgpack.packb({"type": "set_transform", "path": path, "matrix": []})
            if not head.endswith(b"\x90"):  # pragma: no cover - the empty array comes last
                raise ViewerError("unexpected msgpack layout of set_transform")
            scale = np.append(np.asarray(g.meshScale, dtype=float).reshape(3), 1.0)
            self.links.append((gid, path.encode(), head[:-1] + b"\xdc\x00\x10", scale))
        self._matrix = np.empty((16, 9), dtype=np.uint8)
        self._matrix[:, 0] = 0xCB  # msgpack float64
        # the trail: max_points - 1 segments, unused ones collapsed onto the last point
        vertices = 2 * max(max_points - 1, 1)
        marker = os.urandom(12 * vertices)
        node = viewer.vis[SCENE_NODE]["trail"]
        obj = mg.LineSegments(
            mg.PointsGeometry(np.zeros((3, vertices), dtype=np.float32)),
            mg.LineBasicMaterial(color=TRAIL_COLOR, linewidth=2),
        )
        lowered = SetObject(obj, path=node.path).lower()
        position = lowered["object"]["geometries"][0]["data"]["attributes"]["position"]
        position["array"] = umsgpack.Ext(0x17, marker)  # Float32Array, as meshcat packs it
        packed = umsgpack.packb(lowered)
        at = packed.find(marker)
        self._trail = (node.path.lower().encode(), packed[:at], packed[at + len(marker) :])
        pairs = np.arange(vertices // 2)
        self._index = np.stack([pairs, pairs + 1], axis=1).reshape(-1)
        self._xyz = np.empty((vertices, 3), dtype=np.float32)
        self.messages = len(self.links) + 1

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """End-effector positions ``(k, 2)`` of ``k <= max_points`` configurations ``(k, n)``."""
        q = np.ascontiguousarray(q, dtype=float).reshape(-1, self.arm.n_joints)
        out = self._planar[: len(q)]
        self._frames_batch(self._bodies, q, out)
        frame = out[:, self._tip_joint]
        c, s = np.cos(frame[:, 4]), np.sin(frame[:, 4])
        x, y = self._tip
        return np.column_stack([frame[:, 2] + c * x - s * y, frame[:, 3] + s * x + c * y])

    def __call__(self, q: np.ndarray, trail_q: np.ndarray) -> list[tuple[bytes, bytes, bytes]]:
        """Commands placing the arm at ``q`` and the trail through the end effector at
        every row of ``trail_q``."""
        pin = self.pin
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata)
        out = []
        matrix = self._matrix
        for gid, path, head, scale in self.links:
            t = self.gdata.oMg[gid].homogeneous * scale  # = T @ diag(scale)
            matrix[:, 1:] = np.frombuffer(t.T.astype(">f8").tobytes(), np.uint8).reshape(16, 8)
            out.append((b"set_transform", path, head + matrix.tobytes()))
        xyz = self._xyz
        points = self.end_effector(trail_q)
        xyz[:, :2] = points[np.minimum(self._index, len(points) - 1)]
        xyz[:, 2] = self.z
        path, before, after = self._trail
        out.append((b"set_object", path, before + xyz.tobytes() + after))
        return out


@dataclass
class Trial:
    """One recorded trial: joint angles ``(T + 1, n)`` from the start, and how it ended."""

    q: np.ndarray
    event: str


class Viewer:
    """A meshcat page showing a scene: arm, obstacles, destination and trail.

    Parameters
    ----------
    scene
        The :class:`~armrl.model.scene.Scene` to draw.
    host
        Address the web server listens on (``127.0.0.1``: this machine only).
        The ZeroMQ command socket always listens on ``127.0.0.1``.
    port
        Web server port (default: the first free one from 7000).
    timeout
        Seconds to wait for the server's answer to each request.

    Attributes
    ----------
    url
        The page's address.
    vis
        The ``meshcat.Visualizer``.
    robot
        Pinocchio's ``MeshcatVisualizer`` of the arm.

    Raises
    ------
    ViewerError
        If the server does not start or does not answer.
    """

    def __init__(
        self,
        scene,
        host: str = DEFAULT_HOST,
        port: int | None = None,
        timeout: float = REQUEST_TIMEOUT,
    ) -> None:
        with warnings.catch_warnings():  # meshcat 0.3.2 imports zmq.eventloop.ioloop
            warnings.simplefilter("ignore", DeprecationWarning)
            import meshcat
            import meshcat.visualizer
        from pinocchio.visualize import MeshcatVisualizer

        self.scene, self.arm = scene, scene.arm
        self._server = _Server(host, port)
        self._closed = False
        self._finalizer = weakref.finalize(self, self._server.stop)
        try:
            self._window = _window(self._server.zmq_url, self._server.web_url, timeout)
            self.url = self._server.web_url
            self.vis = meshcat.Visualizer(window=self._window)
            arm = self.arm
            # the visual geometry only: hidden collision meshes would not follow the arm
            self.robot = MeshcatVisualizer(arm.model, None, arm.visual_model)
            with self._guard():
                self.robot.initViewer(viewer=self.vis)
                self.robot.loadViewerModel(rootNodeName=ARM_NODE)
                self._draw_scene()
                self._set_camera()
                self.robot.display(np.clip(np.zeros(arm.n_joints), arm.lower, arm.upper))
        except BaseException:
            self.close()
            raise

    # -- plumbing -------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _guard(self):
        """Turn ZeroMQ errors (a dead server, a timeout) into :class:`ViewerError`."""
        if self._closed:
            raise ViewerError("the viewer is closed")
        import zmq

        try:
            yield
        except zmq.ZMQError as exc:
            if not self._server.alive():
                raise ViewerError("the meshcat server stopped") from exc
            raise ViewerError(f"the meshcat server did not answer ({exc})") from exc

    @property
    def zmq_url(self) -> str:
        """The server's ZeroMQ command address (on ``127.0.0.1``)."""
        return self._server.zmq_url

    def frame_encoder(self, max_points: int) -> _FrameEncoder:
        """Packed commands of live frames with trails of up to ``max_points`` points."""
        return _FrameEncoder(self, max_points)

    @property
    def server_pid(self) -> int:
        """Process id of the meshcat server."""
        return self._server.pid

    def alive(self) -> bool:
        """Whether the viewer is open and its server running."""
        return not self._closed and self._server.alive()

    def set_timeout(self, seconds: float) -> None:
        """Seconds to wait for each answer of the server from now on."""
        self._window.set_timeout(seconds)

    def open(self) -> None:
        """Open the page in the user's web browser."""
        import webbrowser

        webbrowser.open(self.url, new=2)

    def close(self) -> None:
        """Disconnect and stop the server (safe to call twice)."""
        self._closed = True
        window = getattr(self, "_window", None)
        if window is not None:
            try:
                window.close()
            except Exception:  # closing anyway
                pass
        self._finalizer()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- drawing --------------------------------------------------------------------------------
    def _draw_scene(self) -> None:
        import meshcat.geometry as mg

        z = self.arm.plane_z
        root = self.vis[SCENE_NODE]
        material = mg.MeshPhongMaterial(color=OBSTACLE_COLOR, opacity=0.85, transparent=True)
        for o in self.scene.obstacles:
            node = root["obstacles"][o.name or "obstacle"]
            x, y = o.center
            if o.kind == "circle":
                node.set_object(mg.Cylinder(OBSTACLE_VIEW_HEIGHT, o.radius), material)
                node.set_transform(_translation(x, y, z) @ _ROT_X90)
            else:
                size = [o.size[0], o.size[1], OBSTACLE_VIEW_HEIGHT]
                node.set_object(mg.Box(size), material)
                node.set_transform(_translation(x, y, z) @ _rot_z(o.angle))
        goal = root["goal"]
        goal.set_object(
            mg.Sphere(self.scene.config.goal.tolerance),
            mg.MeshPhongMaterial(color=GOAL_COLOR, opacity=0.6, transparent=True),
        )
        goal.set_transform(_translation(*self.scene.goal, z))

    def _set_camera(self) -> None:
        """Look down on the arm's plane, slightly tilted, with its whole reach in view."""
        _, reach = self.arm.reach()
        bx, by = self.arm.base_xy
        distance = 1.15 * max(reach, 0.1) / math.tan(math.radians(75 / 2))
        tilt = math.radians(25)
        self.vis["/Cameras/default"].set_transform(_translation(bx, by, self.arm.plane_z))
        # the camera's position is in three.js's y-up frame: (x, z, -y) of the world
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", [0.0, distance * math.cos(tilt), distance * math.sin(tilt)]
        )

    def show(self, q: np.ndarray) -> None:
        """Place the arm at joint angles ``q`` ``(n,)``."""
        with self._guard():
            self.robot.display(np.asarray(q, dtype=float))

    def set_trail(self, points: np.ndarray, color: int = TRAIL_COLOR, name: str = "trail") -> None:
        """Draw a polyline through end-effector positions ``(k, 2)`` in the arm's plane."""
        import meshcat.geometry as mg

        with self._guard():
            self.vis[SCENE_NODE][name].set_object(
                mg.LineSegments(
                    mg.PointsGeometry(_segments(points, self.arm.plane_z)),
                    mg.LineBasicMaterial(color=color, linewidth=2),
                )
            )

    def animate(
        self, trials: Sequence[Trial], fps: float | None = None, hold: float = 0.5, loop=True
    ) -> None:
        """Play recorded trials one after the other as a meshcat animation.

        Each trial's end-effector path is drawn in the colour of its outcome
        (:data:`EVENT_COLORS`) and shown while the trial plays; the arm holds its
        last pose for ``hold`` seconds before the next trial starts.

        Parameters
        ----------
        trials
            The :class:`Trial` records (see :func:`record_trials`).
        fps
            Frames per second (default: one frame per control period, real time).
        hold
            Seconds of pause after each trial.
        loop
            Repeat the animation for ever (otherwise play it once).
        """
        from meshcat.animation import Animation

        if not trials:
            raise ValueError("no trials to animate")
        fps = float(fps or 1.0 / self.scene.control_period)
        pause = max(1, round(hold * fps))
        anim = Animation(default_framerate=fps)
        robot, live = self.robot, self.robot.viewer
        frame = 0
        with self._guard():
            trails = self.vis[SCENE_NODE]["replay"]
            for k, trial in enumerate(trials):
                name = f"trial{k:03d}"
                q = np.asarray(trial.q, dtype=float)
                trails[name].set_object(self._trail_object(trial))
                start, end = frame, frame + len(q) - 1 + pause
                track = anim.at_frame(trails, start)[name]
                track.set_property("visible", "boolean", True)
                if k > 0:
                    anim.at_frame(trails, 0)[name].set_property("visible", "boolean", False)
                if k < len(trials) - 1:
                    anim.at_frame(trails, end + 1)[name].set_property("visible", "boolean", False)
                try:
                    for i, qi in enumerate(q):
                        robot.viewer = anim.at_frame(self.vis, start + i)
                        robot.display(qi)
                    robot.viewer = anim.at_frame(self.vis, end)
                    robot.display(q[-1])
                finally:
                    robot.viewer = live
                frame = end + 1
            robot.display(np.asarray(trials[0].q[0], dtype=float))
            self.vis.set_animation(anim, play=True, repetitions=math.inf if loop else 1)

    def _trail_object(self, trial: Trial):
        import meshcat.geometry as mg

        path = self.arm.end_effector(np.asarray(trial.q, dtype=float))
        return mg.LineSegments(
            mg.PointsGeometry(_segments(path, self.arm.plane_z)),
            mg.LineBasicMaterial(color=EVENT_COLORS.get(trial.event, TRAIL_COLOR), linewidth=2),
        )

    def static_html(self) -> str:
        """The page as one self-contained HTML document (meshcat's JavaScript inlined)."""
        with self._guard():
            return self.vis.static_html()

    def write_html(self, path: str | os.PathLike) -> Path:
        """Write :meth:`static_html` to ``path``; returns the path."""
        path = Path(path)
        path.write_text(self.static_html(), encoding="utf-8")
        return path


# -- live training -------------------------------------------------------------------------------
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


# -- replays -------------------------------------------------------------------------------------
def record_trials(
    scene, agent, control: str, trials: int, seed: int = 0, lane: int = 0
) -> list[Trial]:
    """Run the greedy policy of one lane of saved agents from random starts.

    Parameters
    ----------
    scene, agent, control
        As returned by :func:`armrl.train.runs.load_run` (``config.control``).
    trials
        Number of trials.
    seed
        Seed of the random starts.
    lane
        The agent (lane) to run.

    Returns
    -------
    list of Trial
        The joint angles of every trial from its start, and its outcome.
    """
    from armrl.sim.batch import EVENT_NAMES, BatchSim, StartSampler

    batch = agent.batch
    if not 0 <= lane < batch:
        raise ValueError(f"lane must be in [0, {batch}), got {lane}")
    sim = BatchSim(scene, batch, control)
    sampler = StartSampler(sim, [np.random.default_rng([seed, k]) for k in range(batch)])
    sampler.reset(np.arange(batch))
    active = np.zeros(batch, dtype=bool)
    active[lane] = True
    saved = agent.rng.copy()
    out = []
    try:
        for _ in range(trials):
            path = [sim.q[lane].copy()]
            while True:
                result = sim.step(agent.act(sim.observation(), greedy=True, active=active))
                path.append(sim.q[lane].copy())
                if result.terminated[lane] or result.truncated[lane]:
                    out.append(Trial(np.array(path), EVENT_NAMES[int(result.event[lane])]))
                    break
            sampler.reset(np.array([lane]))
    finally:
        agent.rng[...] = saved
    return out


if __name__ == "__main__":
    if "--serve" in sys.argv[1:]:
        _serve()
    else:
        sys.exit("usage: python -m armrl.viz.viewer --serve [--host H] [--port P] [--parent PID]")
