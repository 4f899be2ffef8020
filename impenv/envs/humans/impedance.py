"""The impedance human: a hand mass driven by the Table I impedance toward x_d."""

from __future__ import annotations

from typing import Any

import numpy as np
import pymunk

from impenv._checks import check_array_range
from impenv.envs.humans.common import (
    SET_FORCE,
    SHARED_CONFIG,
    NeuralNoise,
    check_common_params,
    scaled_draw,
)
from impenv.envs.humans.protocol import Human, check_param_keys
from impenv.envs.rendering import draw_hand

# Table I of Medina et al.: average hand damping (Ns/m) and stiffness (N/m), (x, y).
TABLE_I = {
    "high": {"damping": (48.07, 60.29), "stiffness": (576.8, 723.5)},
    "low": {"damping": (9.89, 12.4), "stiffness": (118.7, 148.4)},
}

#: Hand mass of the impedance human (kg, per axis); Table I gives no mass, 1.5 kg is of the
#: order of the two-link arm's endpoint mass in its workspace.
IMPEDANCE_HAND_MASS = (1.5, 1.5)


class ImpedanceHuman(Human):
    """Hand of mass m driven by the muscle force ``m ẍ_d + d (ẋ_d - ẋ) + k (x_d - x)``.

    With a stiff grasp the force on the handle is ``u_int = m ë + d ė + k e`` (paper eq. 9), plus
    noise and feedforward error. Parameters (per axis, (2,) arrays): ``mass`` kg, ``damping``
    Ns/m, ``stiffness`` N/m; ``ff_error`` (relative error of the feedforward ``m ẍ_d``),
    ``noise`` (signal-dependent noise coefficient, scalar).
    """

    kind = "impedance"
    param_keys = ("mass", "damping", "stiffness", "ff_error", "noise")
    config_table = SHARED_CONFIG
    MAX_MASS = 100.0  # kg, bound of human_params['mass']

    def __init__(self, preset: str, cfg: dict[str, Any]) -> None:
        super().__init__(preset, cfg)
        self.nominal = {
            "mass": np.array(IMPEDANCE_HAND_MASS, dtype=float),
            "damping": np.array(TABLE_I[preset]["damping"], dtype=float),
            "stiffness": np.array(TABLE_I[preset]["stiffness"], dtype=float),
        }

    def sample_params(self, rng: np.random.Generator, overrides: dict[str, Any]) -> dict:
        """Draw this episode's parameters; ``overrides`` fix any of :attr:`param_keys`."""
        check_param_keys(overrides, self.param_keys)
        r = self.cfg["human_param_range"]
        p = {key: scaled_draw(rng, val, r) for key, val in self.nominal.items()}
        p["ff_error"] = rng.normal(0.0, self.cfg["feedforward_error"], size=2)
        p["noise"] = float(self.cfg["neural_noise"])
        for key, val in overrides.items():
            p[key] = (
                float(val)
                if key == "noise"
                else np.broadcast_to(np.asarray(val, dtype=float), (2,)).copy()
            )
        for key, high, unit in (
            ("mass", self.MAX_MASS, "kg"),
            ("damping", np.inf, "Ns/m"),
            ("stiffness", np.inf, "N/m"),
        ):
            check_array_range(
                f"human_params[{key!r}]",
                p[key],
                0.0,
                high,
                shapes=((2,),),
                unit=unit,
                low_open=True,
            )
        check_common_params(p)
        return p

    def hand_bounds(self, params: dict | None) -> tuple[float, float, float]:
        if params is None:
            r = self.cfg["human_param_range"]
            n = self.nominal
            return (
                float(np.min(n["mass"])) * (1.0 - r),
                float(np.max(n["damping"])) * (1.0 + r),
                float(np.max(n["stiffness"])) * (1.0 + r),
            )
        return (
            float(np.min(params["mass"])),
            float(np.max(params["damping"])),
            float(np.max(params["stiffness"])),
        )

    def build(
        self,
        space: pymunk.Space,
        params: dict,
        x0: np.ndarray,
        v0: np.ndarray,
        dt: float,
        handle: pymunk.Body | None = None,
    ) -> None:
        """Add the hand body at the initial position (m) and velocity (m/s)."""
        self.params = params
        m = params["mass"]
        # pymunk bodies have one mass; the per-axis mass difference is applied as a force.
        self.body = pymunk.Body(float(m[0]), float("inf"))
        self.body.position = (float(x0[0]), float(x0[1]))
        self.body.velocity = (float(v0[0]), float(v0[1]))
        space.add(self.body)
        self._my_scale = float(m[0] / m[1])
        self._matrices = tuple(np.diag(params[k]) for k in ("mass", "damping", "stiffness"))
        self._d = tuple(float(v) for v in params["damping"])
        self._k = tuple(float(v) for v in params["stiffness"])
        self._ff = tuple(float(m[i] * (1.0 + params["ff_error"][i])) for i in range(2))
        self._noise = NeuralNoise(dt, self.cfg["neural_noise_tau"], 2)
        self._c = params["noise"]
        self.muscle = (0.0, 0.0)

    def impedance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand mass (kg), damping (Ns/m), stiffness (N/m), each (2,)."""
        p = self.params
        return p["mass"].copy(), p["damping"].copy(), p["stiffness"].copy()

    def impedance_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand mass (kg), damping (Ns/m), stiffness (N/m) as diagonal (2, 2) matrices."""
        return tuple(m.copy() for m in self._matrices)  # type: ignore[return-value]

    def prepare(self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray, w: np.ndarray) -> None:
        """Desired state at this step's substep times ((n, 2) each) and noise draws (n, 2)."""
        self._xd = xd.tolist()
        self._vd = vd.tolist()
        self._ad = ad.tolist()
        self._w = w.tolist()

    def hand_state(self) -> tuple[float, float, float, float]:
        """Hand position (m) and velocity (m/s): x, y, vx, vy."""
        x, y = self.body.position
        vx, vy = self.body.velocity
        return x, y, vx, vy

    def actuate(self, k: int, hand: tuple[float, ...], fcx: float, fcy: float) -> None:
        """Set the hand's forces for physics substep ``k``; (fcx, fcy) is the grasp force on the
        handle (N), whose reaction acts on the hand."""
        x, y, vx, vy = hand
        xd, vd, ad = self._xd[k], self._vd[k], self._ad[k]
        d, kk, ff = self._d, self._k, self._ff
        fx = ff[0] * ad[0] + d[0] * (vd[0] - vx) + kk[0] * (xd[0] - x)
        fy = ff[1] * ad[1] + d[1] * (vd[1] - vy) + kk[1] * (xd[1] - y)
        fx, fy = self._noise.corrupt(fx, fy, self._w[k], self._c)
        self.muscle = (fx, fy)
        # the pymunk body has mass m_x; scaling the net y force by m_x / m_y gives the y-axis
        # exactly the acceleration (fy - fcy) / m_y.
        SET_FORCE(self.body, (fx - fcx, (fy - fcy) * self._my_scale))

    def draw(self, canvas: Any, handle: np.ndarray) -> None:
        draw_hand(canvas, self.body.position)
