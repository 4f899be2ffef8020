"""The envs' rendering layer: a lazy-pygame canvas in world coordinates, the world-to-pixel map
of a frame, and the scenes the envs draw.

- :class:`RenderView`: the map of a frame (``bounds`` m → ``size`` px), what the envs'
  ``render_view()`` return and video overlays use to draw in the same coordinates.
- :class:`Canvas`: circles, lines, polygons and arrows given in metres on a pixel surface.
- :class:`Viewer`: an env's canvas, created on the first frame.
- :func:`draw_handle_scene`, :func:`draw_hand`, :func:`draw_arm`: the AdmittanceHandle frame and
  its humans; :func:`draw_probe_scene`, :func:`draw_probe_path`: the SlidingProbe frame.

pygame is imported only when a canvas is created, so the envs work without the ``render``
extra unless rendering is requested. ``render_mode="rgb_array"`` draws off-screen (works
headless with ``SDL_VIDEODRIVER=dummy``); ``"human"`` opens a window.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import numpy as np
from gymnasium.error import DependencyNotInstalled

from impenv._checks import check_int, check_interval

Color = tuple[int, int, int]

#: pixel size (width, height) of the envs' frames
FRAME_SIZE = (500, 500)


class RenderView(dict):
    """The world-to-pixel map of a frame: ``bounds`` = (x0, x1, y0, y1) m onto ``size`` =
    (width, height) px, +y up on screen, one scale for both axes (the smaller, so the bounds
    fit).

    A read-only ``dict`` with the keys ``"bounds"`` and ``"size"`` (the form video overlays
    read), which are also attributes; :meth:`pixel` is the map itself.
    """

    __slots__ = ()

    def __init__(self, bounds: Sequence[float], size: Sequence[int]) -> None:
        if len(bounds) != 4 or len(size) != 2:
            raise ValueError(
                f"bounds must be (x0, x1, y0, y1) m and size (width, height) px, got {bounds!r} "
                f"and {size!r}"
            )
        xs = check_interval("bounds (x0, x1)", bounds[:2], -math.inf, math.inf, note="m")
        ys = check_interval("bounds (y0, y1)", bounds[2:], -math.inf, math.inf, note="m")
        s = (check_int("size width", size[0], 1), check_int("size height", size[1], 1))
        super().__init__(bounds=xs + ys, size=s)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) in metres."""
        return self["bounds"]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self["size"]

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        x0, x1, y0, y1 = self["bounds"]
        w, h = self["size"]
        return min(w / (x1 - x0), h / (y1 - y0))

    def pixel(self, p: Sequence[float]) -> tuple[int, int]:
        """World point ``p`` (m) to pixel (column, row), row 0 at the top."""
        x0, _, _, y1 = self["bounds"]
        scale = self.scale
        return (round((p[0] - x0) * scale), round((y1 - p[1]) * scale))

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self["bounds"], self["size"]))

    def _read_only(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("RenderView is read-only")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _read_only
    __ior__ = _read_only


class Canvas:
    """Draw circles, lines and arrows given in metres on a pixel surface.

    ``bounds`` = (x_min, x_max, y_min, y_max) in metres is mapped onto ``size`` pixels with
    +y pointing up on screen (see :class:`RenderView`, :attr:`view`).
    """

    def __init__(
        self,
        render_mode: str,
        bounds: tuple[float, float, float, float],
        size: tuple[int, int] = FRAME_SIZE,
        fps: int = 50,
        title: str = "impenv",
    ) -> None:
        self.view = RenderView(bounds, size)
        try:
            import pygame
        except ImportError as e:  # pragma: no cover - depends on the install
            raise DependencyNotInstalled(
                'pygame is not installed, run `pip install "impenv[render]"`'
            ) from e
        self._pg = pygame
        self.render_mode = render_mode
        self.bounds = self.view.bounds
        self.size = self.view.size
        self.fps = fps
        if render_mode == "human":
            pygame.display.init()
            pygame.display.set_caption(title)
            self.window = pygame.display.set_mode(self.size)
        else:
            self.window = None
        self.surface = pygame.Surface(self.size)
        self.clock = pygame.time.Clock()
        self._scale = self.view.scale

    def px(self, p: Sequence[float]) -> tuple[int, int]:
        """World point (m) to pixel coordinates."""
        return self.view.pixel(p)

    def length(self, metres: float) -> int:
        """World length (m) to pixels, at least 1."""
        return max(1, round(metres * self._scale))

    def alive(self) -> bool:
        """False when a human-mode canvas lost its window (the shared pygame display was closed
        or replaced, e.g. by another env's ``close``)."""
        if self.render_mode != "human":
            return True
        display = self._pg.display
        return (
            self.window is not None and display.get_init() and display.get_surface() is self.window
        )

    def clear(self, color: Color = (255, 255, 255)) -> None:
        self.surface.fill(color)

    def circle(self, center: Sequence[float], radius: float, color: Color, width: int = 0) -> None:
        self._pg.draw.circle(self.surface, color, self.px(center), self.length(radius), width)

    def line(self, a: Sequence[float], b: Sequence[float], color: Color, width: int = 2) -> None:
        self._pg.draw.line(self.surface, color, self.px(a), self.px(b), width)

    def polyline(
        self, points: np.ndarray, color: Color, closed: bool = False, width: int = 1
    ) -> None:
        pts = [self.px(p) for p in np.asarray(points)]
        if len(pts) >= 2:
            self._pg.draw.lines(self.surface, color, closed, pts, width)

    def polygon(self, points: np.ndarray, color: Color) -> None:
        self._pg.draw.polygon(self.surface, color, [self.px(p) for p in np.asarray(points)])

    def arrow(
        self, origin: Sequence[float], vector: Sequence[float], color: Color, width: int = 3
    ) -> None:
        """Arrow from ``origin`` along ``vector`` (both in metres)."""
        o = np.asarray(origin, dtype=float)
        v = np.asarray(vector, dtype=float)
        tip = o + v
        self.line(o, tip, color, width)
        n = float(np.linalg.norm(v))
        if n > 1e-12:
            u = v / n
            head = 0.25 * n
            left = tip - head * (u * np.cos(0.4) - np.array([-u[1], u[0]]) * np.sin(0.4))
            right = tip - head * (u * np.cos(0.4) + np.array([-u[1], u[0]]) * np.sin(0.4))
            self.polygon(np.array([tip, left, right]), color)

    def present(self) -> np.ndarray | None:
        """Finish a frame: an (H, W, 3) uint8 array for rgb_array, or show the window."""
        if self.render_mode == "human":
            assert self.window is not None
            self.window.blit(self.surface, (0, 0))
            self._pg.event.pump()
            self._pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(
            np.array(self._pg.surfarray.pixels3d(self.surface), dtype=np.uint8), (1, 0, 2)
        )

    def close(self) -> None:
        if self.window is not None:
            self._pg.display.quit()
            self.window = None


class Viewer:
    """An env's canvas for ``view``: created on the first :meth:`canvas` call (so pygame is
    imported only when a frame is drawn) and re-created when it is no longer :meth:`Canvas.alive`.
    """

    def __init__(self, render_mode: str | None, view: RenderView, fps: int, title: str) -> None:
        self.render_mode = render_mode
        self.view = view
        self.fps = fps
        self.title = title
        self._canvas: Canvas | None = None

    def canvas(self) -> Canvas:
        """The live canvas (``render_mode`` must be "human" or "rgb_array")."""
        if self._canvas is None or not self._canvas.alive():
            if self.render_mode is None:
                raise ValueError("a Viewer without render_mode cannot draw")
            self._canvas = Canvas(
                self.render_mode, self.view.bounds, self.view.size, self.fps, self.title
            )
        return self._canvas

    def close(self) -> None:
        if self._canvas is not None:
            self._canvas.close()
            self._canvas = None


# --------------------------------------------------------------------- AdmittanceHandle
HANDLE_COLORS: dict[str, Color] = {
    "workspace": (90, 90, 90),
    "path": (200, 200, 200),
    "handle": (40, 90, 220),
    "u_int": (200, 30, 160),
    "u_assist": (30, 160, 60),
    "x_d": (220, 40, 40),
    "human": (230, 150, 60),
    "joint": (120, 80, 40),
}
HANDLE_FORCE_SCALE = 0.01  # m per N, length of the AdmittanceHandle's force arrows
HANDLE_RADIUS = 0.01  # m, drawn radius of the handle
X_D_RADIUS = 0.005  # m, drawn radius of the desired position x_d


def draw_handle_scene(
    cv: Canvas,
    *,
    half_width: float,
    outline: np.ndarray,
    position: np.ndarray,
    x_d: np.ndarray,
    force: np.ndarray,
    assist: np.ndarray,
    draw_human: Callable[[Canvas], None] | None = None,
) -> None:
    """An AdmittanceHandle frame, bottom to top: the workspace square (``±half_width`` m), the
    path ``outline`` (n, 2) m, the human (``draw_human``), the handle at ``position`` (m), the
    interaction force ``force`` and the ``assist`` force (N) as arrows from the handle
    (:data:`HANDLE_FORCE_SCALE` m per N), and the desired position ``x_d`` (m) on top."""
    cv.clear()
    w = half_width
    cv.polyline(np.array([[-w, -w], [w, -w], [w, w], [-w, w]]), HANDLE_COLORS["workspace"], True, 2)
    cv.polyline(outline, HANDLE_COLORS["path"], True, 2)
    if draw_human is not None:
        draw_human(cv)
    cv.circle(position, HANDLE_RADIUS, HANDLE_COLORS["handle"])
    cv.arrow(position, force * HANDLE_FORCE_SCALE, HANDLE_COLORS["u_int"])
    cv.arrow(position, assist * HANDLE_FORCE_SCALE, HANDLE_COLORS["u_assist"])
    cv.circle(x_d, X_D_RADIUS, HANDLE_COLORS["x_d"])


def draw_hand(cv: Canvas, hand: Sequence[float]) -> None:
    """The impedance human's hand at ``hand`` (m)."""
    cv.circle(hand, 0.006, HANDLE_COLORS["human"])


def draw_arm(
    cv: Canvas, shoulder: Sequence[float], elbow: Sequence[float], hand: Sequence[float]
) -> None:
    """A two-link arm: upper arm shoulder → elbow, forearm elbow → hand, joints (all m)."""
    cv.line(shoulder, elbow, HANDLE_COLORS["human"], 6)
    cv.line(elbow, hand, HANDLE_COLORS["human"], 5)
    cv.circle(shoulder, 0.012, HANDLE_COLORS["joint"])
    cv.circle(elbow, 0.009, HANDLE_COLORS["joint"])


# --------------------------------------------------------------------- SlidingProbe
#: fill colour per surface material (others: grey)
MATERIAL_COLORS: dict[str, Color] = {
    "acrylic": (150, 200, 230),
    "file": (120, 120, 130),
    "sponge": (235, 210, 90),
}
PROBE_COLORS: dict[str, Color] = {
    "other_material": (170, 170, 170),
    "surface_line": (40, 40, 40),
    "path": (200, 120, 120),
    "target": (220, 40, 40),
    "probe": (240, 240, 240),
    "probe_outline": (30, 30, 30),
    "force": (20, 120, 20),
}
PROBE_FORCE_SCALE = 0.02  # m per N, length of the probe's force arrow
TARGET_RADIUS = 0.003  # m, drawn radius of the PD target


def draw_probe_scene(
    cv: Canvas,
    *,
    material: str,
    tangent: np.ndarray,
    normal: np.ndarray,
    point: np.ndarray,
    target: np.ndarray,
    position: np.ndarray,
    radius: float,
    force: np.ndarray,
    draw_path: Callable[[Canvas], None] | None = None,
) -> None:
    """A SlidingProbe frame, bottom to top: the surface through ``point`` (m) with unit
    ``tangent`` and outward ``normal`` (filled in the material's colour), the target path
    (``draw_path``), the PD ``target`` (m), the ball probe (``radius`` m) at ``position`` (m),
    and the measured ``force`` (N, probe on environment) as an arrow from the probe's lowest
    point along -normal (:data:`PROBE_FORCE_SCALE` m per N)."""
    cv.clear()
    t, n, q = tangent, normal, point
    color = MATERIAL_COLORS.get(material, PROBE_COLORS["other_material"])
    cv.polygon(np.array([q - 1.0 * t, q + 1.0 * t, q + 1.0 * t - 0.5 * n, q - 0.5 * n - t]), color)
    cv.line(q - 1.0 * t, q + 1.0 * t, PROBE_COLORS["surface_line"], 2)
    if draw_path is not None:
        draw_path(cv)
    cv.circle(target, TARGET_RADIUS, PROBE_COLORS["target"])
    cv.circle(position, radius, PROBE_COLORS["probe"])
    cv.circle(position, radius, PROBE_COLORS["probe_outline"], 2)
    cv.arrow(position - radius * n, PROBE_FORCE_SCALE * force, PROBE_COLORS["force"])


def draw_probe_path(cv: Canvas, points: np.ndarray) -> None:
    """The probe's scripted target path through ``points`` (n, 2) m."""
    cv.polyline(points, PROBE_COLORS["path"], width=1)
