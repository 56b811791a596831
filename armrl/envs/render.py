"""Pictures of the reaching task: the scene on a matplotlib axis (:func:`draw_scene`), and
the frames of ``render_mode="rgb_array"`` (:class:`FrameRenderer`).

The frames are drawn by matplotlib's Agg canvas, with no window and no pyplot, so they
work headless, in a subprocess and under any matplotlib backend.  The scene is drawn
once; each frame redraws only the arm over a copy of it.  matplotlib is imported on
first use, so the environments import without it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from armrl.model.scene import Scene

OBSTACLE = "0.35"  # grey of the obstacles
ARM = "#1f5fa8"  # blue of the links in a frame
RENDER_MODES = ["rgb_array"]


def render_fps(scene: Scene) -> float:
    """Frames per second of real time: one frame a control step of ``scene``."""
    return 1.0 / (scene.config.sim.dt * scene.config.sim.substeps)


def draw_scene(ax, scene: Scene) -> None:
    """Obstacles, the destination and the arm's reach on a matplotlib axis (metres)."""
    from matplotlib.patches import Circle, Polygon

    for o in scene.obstacles:
        if o.kind == "circle":
            ax.add_patch(Circle(o.center, o.radius, color=OBSTACLE))
        else:
            c, s = np.cos(o.angle), np.sin(o.angle)
            w, h = np.asarray(o.size) / 2
            corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) @ np.array([[c, s], [-s, c]])
            ax.add_patch(Polygon(corners + np.asarray(o.center), color=OBSTACLE))
    ax.add_patch(Circle(scene.goal, scene.config.goal.tolerance, color="gold", zorder=5))
    _, outer = scene.arm.reach()
    base = scene.arm.base_xy
    ax.add_patch(Circle(base, outer, fill=False, ls=":", color="0.6"))
    ax.set_xlim(base[0] - outer * 1.1, base[0] + outer * 1.1)
    ax.set_ylim(base[1] - outer * 1.1, base[1] + outer * 1.1)
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)")


class FrameRenderer:
    """RGB frames of an arm in its scene: the obstacles, the destination, the arm's reach,
    its links at the given angles, its end effector and the step count.

    Parameters
    ----------
    scene
        The scene whose arm is drawn.
    size
        ``(width, height)`` of a frame in pixels.
    """

    def __init__(self, scene: Scene, size: tuple[int, int] = (480, 480)) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.scene = scene
        width, height = size
        figure = Figure(figsize=(width / 100, height / 100), dpi=100)
        self._canvas = FigureCanvasAgg(figure)
        ax = figure.add_axes((0, 0, 1, 1))
        draw_scene(ax, scene)
        ax.set_axis_off()
        self._canvas.draw()
        self._background = self._canvas.copy_from_bbox(figure.bbox)
        links = len(scene.arm.segments(np.zeros(scene.arm.n_joints)))
        self._links = [
            ax.plot([], [], color=ARM, lw=5, solid_capstyle="round", animated=True)[0]
            for _ in range(links)
        ]
        # the base is drawn over the links that start at it, so it is redrawn a frame too
        self._base = ax.plot(*scene.arm.base_xy, "s", color="0.15", ms=7, animated=True)[0]
        self._tip = ax.plot([], [], "o", color="crimson", ms=5, animated=True)[0]
        self._text = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", animated=True)
        self._axes = ax

    def frame(self, q: np.ndarray, steps: int | None = None) -> np.ndarray:
        """The picture of the arm at the angles ``q`` ``(n,)``: ``(height, width, 3)``
        ``uint8``, a new array.  ``steps`` is written in a corner if given."""
        q = np.asarray(q, dtype=float)
        for line, seg in zip(self._links, self.scene.arm.segments(q), strict=True):
            line.set_data(seg[:, 0], seg[:, 1])
        tip = self.scene.arm.end_effector(q)
        self._tip.set_data([tip[0]], [tip[1]])
        self._text.set_text("" if steps is None else f"step {steps}")
        self._canvas.restore_region(self._background)
        for artist in (*self._links, self._base, self._tip, self._text):
            self._axes.draw_artist(artist)
        return np.ascontiguousarray(np.asarray(self._canvas.buffer_rgba())[..., :3])


class EnvFrames:
    """The frames an environment's ``render`` returns: built on first use, dropped by
    :meth:`close` and when the environment is copied or pickled (matplotlib's canvas
    does not pickle), and rebuilt when asked for again.

    Parameters
    ----------
    scene
        The environment's scene.
    render_mode
        ``None`` or ``"rgb_array"``; any other is refused, naming those.
    """

    def __init__(self, scene: Scene, render_mode: str | None) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported: None or 'rgb_array' "
                "(armrl train --view streams training to a browser)"
            )
        self.scene, self.render_mode = scene, render_mode
        self._renderer: FrameRenderer | None = None

    def __call__(self, q: np.ndarray, steps: np.ndarray) -> list[np.ndarray] | None:
        """A frame per lane of the angles ``q`` ``(B, n)`` after ``steps`` ``(B,)``; without
        a render mode ``None``, with Gymnasium's warning."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() without a render mode: make the environment with "
                'render_mode="rgb_array" (gymnasium.make or make_vec)'
            )
            return None
        if self._renderer is None:
            self._renderer = FrameRenderer(self.scene)
        return [self._renderer.frame(a, int(k)) for a, k in zip(q, steps, strict=True)]

    def close(self) -> None:
        """Release the canvas."""
        self._renderer = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_renderer": None}
