"""A small lazy-pygame canvas in world coordinates (metres), shared by the env renderers.

pygame is imported only when a canvas is created, so the envs work without the ``render``
extra unless rendering is requested. ``render_mode="rgb_array"`` draws off-screen (works
headless with ``SDL_VIDEODRIVER=dummy``); ``"human"`` opens a window.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium.error import DependencyNotInstalled

Color = tuple[int, int, int]


class Canvas:
    """Draw circles, lines and arrows given in metres on a pixel surface.

    ``bounds`` = (x_min, x_max, y_min, y_max) in metres is mapped onto ``size`` pixels with
    +y pointing up on screen.
    """

    def __init__(
        self,
        render_mode: str,
        bounds: tuple[float, float, float, float],
        size: tuple[int, int] = (500, 500),
        fps: int = 50,
        title: str = "impenv",
    ) -> None:
        try:
            import pygame
        except ImportError as e:  # pragma: no cover - depends on the install
            raise DependencyNotInstalled(
                'pygame is not installed, run `pip install "impenv[render]"`'
            ) from e
        self._pg = pygame
        self.render_mode = render_mode
        self.bounds = bounds
        self.size = size
        self.fps = fps
        if render_mode == "human":
            pygame.display.init()
            pygame.display.set_caption(title)
            self.window = pygame.display.set_mode(size)
        else:
            self.window = None
        self.surface = pygame.Surface(size)
        self.clock = pygame.time.Clock()
        x0, x1, y0, y1 = bounds
        self._scale = min(size[0] / (x1 - x0), size[1] / (y1 - y0))

    def px(self, p: Sequence[float]) -> tuple[int, int]:
        """World point (m) to pixel coordinates."""
        x0, _, _, y1 = self.bounds
        return (round((p[0] - x0) * self._scale), round((y1 - p[1]) * self._scale))

    def length(self, metres: float) -> int:
        """World length (m) to pixels, at least 1."""
        return max(1, round(metres * self._scale))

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
