"""Rendering of a batched env: sub-env 0, drawn as the single env draws its frame."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from impenv.envs.rendering import RenderView


class RendersSubEnvZero:
    """``render()``, ``render_view()`` and ``close_extras()`` of a batched env that keeps its
    single env in ``self.single``: the frame is sub-env 0's, in the single env's view.
    Subclasses set :attr:`render_title`, ``_viewer = None`` and ``_started`` and draw the scene
    in :meth:`_draw`."""

    render_title: ClassVar[str]
    single: Any
    render_mode: str | None
    metadata: dict[str, Any]
    _viewer: Any
    _started: bool

    def render_view(self) -> RenderView:
        """The world-to-pixel map of the frames :meth:`render` draws: the single env's."""
        return self.single.render_view()

    def render(self) -> np.ndarray | None:
        """rgb_array (H, W, 3) of sub-env 0, drawn as the single env draws its frame."""
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn("You are calling render method without specifying any render mode.")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        from impenv.envs.rendering import Viewer

        if self._viewer is None:
            self._viewer = Viewer(
                self.render_mode, self.render_view(), self.metadata["render_fps"], self.render_title
            )
        cv = self._viewer.canvas()
        self._draw(cv)
        return cv.present()

    def _draw(self, canvas: Any) -> None:
        raise NotImplementedError

    def close_extras(self, **kwargs: Any) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self.single.close()
