"""What both simulated humans share: config keys, parameter draws and checks, neural noise.

Per-episode parameters are domain-randomised: every nominal impedance value is scaled by
``U(1 - r, 1 + r)`` with ``r = human_param_range`` (:func:`scaled_draw`).

Noise models (used by both humans):

- *Signal-dependent neural noise* (:class:`NeuralNoise`): the muscle force (impedance human) or
  joint torque (arm) is multiplied by ``1 + noise * z(t)`` where ``z`` is a unit-variance
  first-order low-pass (time constant ``neural_noise_tau``) Gaussian process, per axis / joint.
- *Feedforward specification error*: the feedforward term is scaled by ``1 + ff_error`` per
  axis / joint, ``ff_error ~ N(0, feedforward_error²)`` drawn once per episode (a wrong
  internal model of the own limb and of the handle).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pymunk

from impenv._checks import check_array_range, check_range
from impenv.envs.config import Param, Real

MAX_FF_ERROR = 1.0  # bound of |ff_error| (relative feedforward scale error)
MAX_NOISE = 1.0  # bound of the signal-dependent noise coefficient (relative std)

#: config keys shared by the two human models
SHARED_CONFIG = {
    "human_param_range": Param(
        0.1, Real(0.0, 1.0, high_open=True), "relative half-width of the U(1-r, 1+r) draws"
    ),
    "feedforward_error": Param(
        0.05, Real(0.0, MAX_FF_ERROR), "std of the relative feedforward scale error"
    ),
    "neural_noise": Param(
        0.02, Real(0.0, MAX_NOISE), "signal-dependent noise coefficient (relative std)"
    ),
    "neural_noise_tau": Param(0.02, Real(0.0, 10.0), "s, low-pass time constant of the noise"),
}

#: pymunk property setters called directly: they skip pymunk's per-instance ``__setattr__``
#: hook in the physics loop.
SET_FORCE = pymunk.Body.force.fset
SET_TORQUE = pymunk.Body.torque.fset


def scaled_draw(rng: np.random.Generator, nominal: np.ndarray, r: float) -> np.ndarray:
    """``nominal`` scaled elementwise by ``U(1 - r, 1 + r)`` draws from ``rng``."""
    return nominal * rng.uniform(1.0 - r, 1.0 + r, size=nominal.shape)


def check_common_params(p: dict[str, Any]) -> None:
    """Validate the parameters both humans share: ``ff_error`` (2,) in [-1, 1], ``noise`` in
    [0, 1]."""
    check_array_range(
        "human_params['ff_error']", p["ff_error"], -MAX_FF_ERROR, MAX_FF_ERROR, shapes=((2,),)
    )
    check_range("human_params['noise']", p["noise"], 0.0, MAX_NOISE)


class NeuralNoise:
    """Unit-variance first-order low-pass Gaussian noise, advanced one physics step at a time.

    ``dt`` the physics step (s), ``tau`` the time constant (s; 0: white), ``dim`` the number of
    independent channels.
    """

    def __init__(self, dt: float, tau: float, dim: int) -> None:
        self.a = math.exp(-dt / tau) if tau > 0 else 0.0
        self.b = math.sqrt(1.0 - self.a * self.a)
        self.z = [0.0] * dim

    def corrupt(self, f0: float, f1: float, w: np.ndarray, c: float) -> tuple[float, float]:
        """Advance the two noise states with white draws ``w`` (2,) and return the
        signal-dependent noisy pair ``f_i + c |f_i| z_i``."""
        z = self.z
        z[0] = self.a * z[0] + self.b * w[0]
        z[1] = self.a * z[1] + self.b * w[1]
        return f0 + c * abs(f0) * z[0], f1 + c * abs(f1) * z[1]
