"""SurfaceForce-v0: hold a normal force while sliding at a set speed on a hidden surface.

A polishing-style task on the SlidingProbe physics (:mod:`impenv.envs.sliding_probe`): the
material and the inclination are drawn per episode and hidden from the observation.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from impenv._checks import check_array_range, check_choice, check_range
from impenv.envs.config import Check, Param, Real
from impenv.envs.placement import weight_force
from impenv.envs.probe_config import SHARED_CONFIG
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.envs.surfaces import PRESET_NAMES, PRESETS, Surface, get_surface


def _check_materials(name: str, value: Any) -> None:
    if isinstance(value, str) or not hasattr(value, "__iter__"):
        raise ValueError(f"{name} must be a non-empty sequence of preset names, got {value!r}")
    materials = tuple(value)
    if not materials:
        raise ValueError(f"{name} must be a non-empty sequence of preset names")
    for item in materials:
        check_choice(name, item, PRESETS)


def _check_angle_range(name: str, value: Any) -> None:
    angles = check_array_range(
        name, value, -90.0, 90.0, shapes=((2,),), unit="deg", low_open=True, high_open=True
    )
    lo, hi = float(angles[0]), float(angles[1])
    if lo > hi:
        raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")


#: SurfaceForce's own keys.
FORCE_CONFIG: dict[str, Param] = {
    "force_setpoint": Param(1.0, Real(0.0, 50.0, low_open=True), "N, normal force set point"),
    "speed_setpoint": Param(0.02, Real(0.0, 1.0, low_open=True), "m/s, along +t"),
    "target_speed": Param(0.1, Real(0.0, 10.0, low_open=True), "m/s per unit action"),
    "max_target_offset": Param(0.03, Real(0.0, 0.5, low_open=True), "m, leash around probe"),
    "initial_gap": Param(0.003, Real(0.0, 0.1), "m, ball-surface distance at reset"),
    "start_offset": Param(0.05, Real(-0.5, 0.5), "m, start before the view centre along t"),
    "materials": Param(PRESET_NAMES, Check(_check_materials), "drawn uniformly per episode"),
    "angle_range": Param((-30.0, 30.0), Check(_check_angle_range), "deg, drawn uniformly"),
    "force_weight": Param(1.0, Real(0.0, 1e6), "reward weight of the force error"),
    "speed_weight": Param(0.5, Real(0.0, 1e6), "reward weight of the speed error"),
    "action_weight": Param(0.05, Real(0.0, 1e6), "reward weight of the squared action"),
}


class SurfaceForceEnv(SlidingProbeEnv):
    """Polishing-style task: hold a normal force while sliding at a set speed on a hidden surface.

    Each episode draws the material from ``materials`` and the orientation uniformly from
    ``angle_range`` (deg) with ``self.np_random``, unless ``surface`` / ``angle`` are given;
    neither is in the observation (``info`` has them as ground truth). The probe starts at rest
    ``initial_gap`` m above the surface, ``start_offset`` m before the view centre along the
    surface, with the PD target on it: the agent's job is the force regulation in contact.

    ## Action space
    ``Box(-1, 1, (2,), float32)``: PD-target velocity command in the world frame,
    ``xdot_T = action * target_speed`` (m/s, default 0.1 m/s), integrated over the step. The
    target is kept within ``max_target_offset`` m (default 0.03 m) of the probe, so the PD
    force cannot wind up beyond ``p_gain * max_target_offset`` (6 N). Out-of-range actions are
    clipped; NaN/inf raise ``ValueError``.

    ## Observation space
    As :class:`SlidingProbeEnv` (filtered position, velocity, filtered force, PD target).

    ## Reward
    ``r = -w_f |f_n - f_ref| / f_ref - w_v |v_t - v_ref| / v_ref - w_a |a|²`` with the true
    normal force ``f_n = -n·f`` (N, 0 in free space), the tangential velocity ``v_t = t·v``
    (m/s, ``t`` = ``info["surface_tangent"]``), set points ``force_setpoint`` (1.0 N) and
    ``speed_setpoint`` (0.02 m/s). Terms in ``info["reward_terms"]``. Scale: the errors are
    relative, so a probe at rest in free space costs ``w_f + w_v`` = 1.5 per step (−750 over the
    500-step episode) and a perfect controller 0; the registered ``reward_threshold`` is the
    scripted force controller's return (see ``impenv/__init__.py``).

    ## Episode
    Never terminates; truncated by the registration (``max_episode_steps=500``: 5 s).
    """

    config_table: ClassVar[dict[str, Param]] = {**SHARED_CONFIG, **FORCE_CONFIG}

    def __init__(
        self,
        render_mode: str | None = None,
        surface: str | Surface | None = None,
        angle: float | None = None,
        config: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(render_mode=render_mode, surface=surface, angle=angle, config=config)

    def _check_task_args(self, surface: Any, angle: Any) -> None:
        if surface is not None:
            get_surface(surface)
        if angle is not None:
            check_range("angle", angle, -90.0, 90.0, unit="deg", low_open=True, high_open=True)

    def _surface_point(self) -> np.ndarray:
        return np.zeros(2)  # the surface passes through the world origin

    def _reset_task(self) -> None:
        c = self.config
        if self._surface_arg is None:
            names = tuple(c["materials"])
            surface = names[int(self.np_random.integers(len(names)))]
        else:
            surface = self._surface_arg
        if self._angle_arg is None:
            lo, hi = (float(v) for v in c["angle_range"])
            angle = float(self.np_random.uniform(lo, hi))
        else:
            angle = float(self._angle_arg)
        self._set_surface(surface, angle)

    def _initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        p0 = (
            self._q
            + (c["probe_radius"] + c["initial_gap"]) * self._n_vec
            - c["start_offset"] * self._t_vec
        )
        return p0, p0 - weight_force(c) / c["p_gain"]

    def _targets(self, action: np.ndarray) -> list[tuple[float, float, float, float]]:
        c = self.config
        agent_dt, dt = c["agent_dt"], c["physics_dt"]
        start = self._target
        end = start + action * c["target_speed"] * agent_dt
        probe = np.array(self._body.position)
        off = end - probe
        dist = float(np.linalg.norm(off))
        if dist > c["max_target_offset"]:
            end = probe + off * (c["max_target_offset"] / dist)
        end = np.clip(end, -0.9, 0.9)
        vx, vy = ((end - start) / agent_dt).tolist()
        sx, sy = start.tolist()
        return [(sx + vx * j * dt, sy + vy * j * dt, vx, vy) for j in range(self._n_sub + 1)]

    def _reward(
        self, action: np.ndarray, truth: dict[str, np.ndarray]
    ) -> tuple[float, dict[str, float]]:
        c = self.config
        f_n = float(-truth["force"][-1] @ self._n_vec)
        v_t = float(truth["velocity"][-1] @ self._t_vec)
        terms = {
            "force": -c["force_weight"] * abs(f_n - c["force_setpoint"]) / c["force_setpoint"],
            "speed": -c["speed_weight"] * abs(v_t - c["speed_setpoint"]) / c["speed_setpoint"],
            "action": -c["action_weight"] * float(action @ action),
        }
        return float(sum(terms.values())), terms

    def _view_center(self) -> tuple[float, float]:
        return 0.0, 0.0

    def _render_path(self, cv: Any) -> None:
        return None
