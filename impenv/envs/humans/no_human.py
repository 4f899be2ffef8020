"""The "none" human: no grasp, the handle moves under the assist force only."""

from __future__ import annotations

from typing import Any

import numpy as np
import pymunk

from impenv.envs.humans.protocol import Human, check_param_keys


class NoHuman(Human):
    """No grasp: the handle moves under the assist force only (for tests of the admittance)."""

    kind = "none"
    param_keys: tuple[str, ...] = ()

    def sample_params(self, rng: np.random.Generator, overrides: dict[str, Any]) -> dict:
        check_param_keys(overrides, self.param_keys)
        return {}

    def build(
        self,
        space: pymunk.Space,
        params: dict,
        x0: np.ndarray,
        v0: np.ndarray,
        dt: float,
        handle: pymunk.Body | None = None,
    ) -> None:
        """The "hand" is the handle itself: the grasp force is identically zero."""
        if handle is None:
            raise ValueError("NoHuman.build needs the handle body")
        self.params = params
        self.body = handle
        self.muscle = (0.0, 0.0)

    def hand_state(self) -> tuple[float, float, float, float]:
        x, y = self.body.position
        vx, vy = self.body.velocity
        return x, y, vx, vy

    def impedance_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))
