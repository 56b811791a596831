"""Browser views of the arm with meshcat: a scene, live frames, replays and static HTML pages.

:class:`Viewer` starts its own meshcat server (:mod:`armrl.viz.server`) and draws a
:class:`~armrl.model.scene.Scene`: the arm from the URDF's visual geometry (Pinocchio's
:class:`pinocchio.visualize.MeshcatVisualizer`, so any planar arm of any number of
links), the obstacles as cylinders and boxes, the destination as a sphere of the
goal tolerance's radius and the end effector's trail as line segments.

:meth:`Viewer.frame_encoder` packs the commands of live frames (see
:mod:`armrl.viz.live`); :meth:`Viewer.animate` turns recorded trials
(:func:`armrl.viz.record.record_trials`) into a meshcat animation (``armrl view``), and
:meth:`Viewer.static_html` into a page that opens offline from disk.
"""

from __future__ import annotations

import contextlib
import math
import os
import warnings
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from armrl.viz.server import DEFAULT_HOST, MeshcatServer, ViewerError, connect_window

if TYPE_CHECKING:
    from armrl.viz.record import Trial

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
REQUEST_TIMEOUT = 5.0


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

        from armrl.errors import PlanarModelError
        from armrl.sim.planar import planar_model

        arm = viewer.arm
        self.z, self.pin = arm.plane_z, pin
        # the trail's end-effector positions by the simulator's own planar model (exact, see
        # armrl.sim.planar): a tenth of the cost of Arm.end_effector on a trial's states;
        # arms the planar model does not take (box or sphere links) by Pinocchio's
        try:
            self.end_effector = planar_model(arm).end_effector
        except PlanarModelError:
            self.end_effector = arm.end_effector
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


class Viewer:
    """A meshcat page showing a scene: arm, obstacles, destination and trail.

    The arm is drawn from its URDF's ``<visual>`` geometry: primitives, and mesh files
    (STL, OBJ and COLLADA DAE, named by a path, a ``file://`` or a ``package://`` URI;
    :class:`~armrl.model.arm.Arm` has already resolved them to absolute paths), each sent
    to the page as the file's own bytes and read there by three.js's loaders, scaled by
    the visual's ``scale``.  Like assimp in coal, which checks the collision meshes,
    meshcat's COLLADA reading keeps the file's coordinates as they are: a DAE's
    ``<up_axis>`` and ``<unit>`` are not applied, so the visual matches the collision
    mesh (rviz would scale such a file by its unit).

    Everything is drawn in the arm's *plane frame* (:mod:`armrl.model.plane`,
    ``arm.plane`` is the rotation world -> plane): meshcat's world is that frame, in
    which the arm moves in the x-y plane at height ``arm.plane_z``.  The camera looks
    down on that plane from its +z side, tilted by 25 degrees, with the plane's x to the
    right and its y up the screen.  For a horizontal arm (axes along world z) the plane
    frame is the world frame: the view from above.  For an arm in a vertical plane, the
    plane's y is world up (world up projected into the plane, for a tilted one), so
    gravity points down the screen and the drawing is upright: the arm seen face-on,
    from the side its first joint's axis points to.  meshcat's grid is then the arm's
    vertical plane, not the floor.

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
        self._server = MeshcatServer(host, port)
        self._closed = False
        self._finalizer = weakref.finalize(self, self._server.stop)
        try:
            self._window = connect_window(self._server.zmq_url, self._server.web_url, timeout)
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
            The :class:`~armrl.viz.record.Trial` records (see
            :func:`~armrl.viz.record.record_trials`).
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
