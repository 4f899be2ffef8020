"""Episode metrics for assistive controllers (pure numpy, SI units).

AdmittanceHandle metrics are computed over every physics-rate sensor sample of an episode, using
the simulator's ground truth (noise-free interaction force ``u_int`` and true desired position
``x_d``). Sign conventions as in the env: ``u_int`` is the force the human applies to the handle,
``u_assist`` the assistive force added to the admittance dynamics.

SurfaceForce metrics use the ground-truth normal force ``f_n = -f . n`` (N, the force the probe
presses into the surface; ``f`` is the force applied by the probe on the surface and ``n`` the
outward normal) and the signed tangential velocity ``v . t`` (m/s, along the env's tangent).

:class:`Episode` is the record of one evaluation episode that the evaluation loop fills and the
plots, videos and datasets read; :func:`handle_samples` and :func:`surface_samples` turn it
into per-sensor-sample arrays through the sensor contract (:mod:`impenv.contracts`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from impenv.contracts import FeatureLayout, HandleTruth, ProbeTruth, SensorBatch, concatenate

#: Metric key -> (label, unit) for tables; the order is the table order.
HANDLE_METRICS: dict[str, tuple[str, str]] = {
    "human_effort": ("human effort mean |u_int|", "N"),
    "human_power": ("human power mean |u_int . xdot|", "W"),
    "deviation": ("deviation mean |x - x_d|", "m"),
    "assistive_work": ("assistive work int u_assist . xdot dt", "J"),
    "jerk": ("jerk RMS |d^3x/dt^3|", "m/s^3"),
    "return": ("episode return", "-"),
}
SURFACE_METRICS: dict[str, tuple[str, str]] = {
    "normal_force_rms_error": ("normal-force RMS error (in contact)", "N"),
    "speed_error": ("tangential-speed RMS error (in contact)", "m/s"),
    "contact_fraction": ("fraction of steps in contact", "-"),
    "mean_normal_force": ("mean normal force (in contact)", "N"),
    "return": ("episode return", "-"),
}


def human_effort(force: np.ndarray) -> float:
    """Mean Euclidean norm of the interaction force, ``force`` (n, d) N -> N."""
    return float(np.mean(np.linalg.norm(force, axis=1)))


def human_power(force: np.ndarray, velocity: np.ndarray) -> float:
    """Mean magnitude of the human's mechanical power ``|u_int . xdot|`` (W)."""
    return float(np.mean(np.abs(np.sum(force * velocity, axis=1))))


def deviation(position: np.ndarray, desired: np.ndarray) -> float:
    """Mean distance of the handle from the desired position (m)."""
    return float(np.mean(np.linalg.norm(position - desired, axis=1)))


def work(force: np.ndarray, velocity: np.ndarray, dt: np.ndarray) -> float:
    """Work ``sum_k (f_k . v_k) dt_k`` (J) done by ``force`` (n, d) N on a body moving at
    ``velocity`` (n, d) m/s, sample durations ``dt`` (n,) s (rectangle rule)."""
    return float(np.sum(np.sum(force * velocity, axis=1) * dt))


def rms_jerk(acceleration: np.ndarray, t: np.ndarray) -> float:
    """RMS norm of the jerk, the backward difference of ``acceleration`` (n, d) over ``t`` (n,)."""
    if len(t) < 2:
        return 0.0
    jerk = np.diff(acceleration, axis=0) / np.diff(t)[:, None]
    return float(np.sqrt(np.mean(np.sum(jerk**2, axis=1))))


def sample_durations(t: np.ndarray) -> np.ndarray:
    """Duration (s) each sample stands for: the gap to the previous sample (first: the next)."""
    if len(t) < 2:
        return np.zeros(len(t))
    gaps = np.diff(t)
    return np.concatenate([gaps[:1], gaps])


def handle_metrics(
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    force: np.ndarray,
    desired: np.ndarray,
    assist: np.ndarray,
    episode_return: float,
) -> dict[str, float]:
    """All AdmittanceHandle metrics of one episode from per-sample arrays (see the keys of
    :data:`HANDLE_METRICS`). ``force`` is the true u_int, ``assist`` the applied u_assist (N)."""
    return {
        "human_effort": human_effort(force),
        "human_power": human_power(force, velocity),
        "deviation": deviation(position, desired),
        "assistive_work": work(assist, velocity, sample_durations(t)),
        "jerk": rms_jerk(acceleration, t),
        "return": float(episode_return),
    }


def surface_metrics(
    t: np.ndarray,
    normal_force: np.ndarray,
    tangential_speed: np.ndarray,
    in_contact: np.ndarray,
    force_setpoint: float,
    speed_setpoint: float,
    episode_return: float,
    settle_time: float = 0.0,
) -> dict[str, float]:
    """SurfaceForce metrics over the steps in contact, from ``settle_time`` (s) after the first
    contact on (the approach and the impact transient are the controller's to choose, the
    regulation while sliding is what is scored). Errors are NaN if the probe never touched
    or the set point is NaN (SlidingProbe has none)."""
    in_contact = np.asarray(in_contact, dtype=bool)
    scored = np.zeros_like(in_contact)
    if in_contact.any():
        t_first = t[np.argmax(in_contact)]
        scored = in_contact & (t >= t_first + settle_time)
    if scored.any():
        f_err = normal_force[scored] - force_setpoint
        v_err = tangential_speed[scored] - speed_setpoint
        rms_f = float(np.sqrt(np.mean(f_err**2)))
        rms_v = float(np.sqrt(np.mean(v_err**2)))
        mean_f = float(np.mean(normal_force[scored]))
    else:
        rms_f = rms_v = mean_f = float("nan")
    return {
        "normal_force_rms_error": rms_f,
        "speed_error": rms_v,
        "contact_fraction": float(np.mean(in_contact)) if len(in_contact) else 0.0,
        "mean_normal_force": mean_f,
        "return": float(episode_return),
    }


def summarize(records: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Per metric: mean and (population) std over episodes, NaN-aware; keys of the first record."""
    if not records:
        return {}
    out = {}
    for key in records[0]:
        values = np.array([float(r[key]) for r in records], dtype=float)
        finite = values[np.isfinite(values)]
        out[key] = {
            "mean": float(np.mean(finite)) if finite.size else float("nan"),
            "std": float(np.std(finite)) if finite.size else float("nan"),
            "n": int(finite.size),
        }
    return out


def relative_reduction(value: float, baseline: float) -> float:
    """Fractional reduction ``1 - value / baseline`` (0.4 = 40 % lower than the baseline)."""
    return float(1.0 - value / baseline)


@dataclass
class Episode:
    """Everything recorded in one episode (agent rate unless stated).

    ``infos`` has the reset info first (T + 1 entries, like ``obs``); ``actions``, ``rewards``,
    ``terminations`` and ``truncations`` have one entry per step (T). ``layout`` is the
    observation layout of the env the policy ran on (:func:`impenv.contracts.observation_layout`),
    so consumers find the observation blocks by name. ``frames`` are ``rgb_array`` renders taken
    after the steps listed in ``frame_steps`` (0: after reset). ``meta`` describes the run for
    titles: ``env_id``, ``policy``, ``variant`` (e.g. "human=impedance, preset=low").
    """

    seed: int
    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    infos: list[dict] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    terminations: list[bool] = field(default_factory=list)
    truncations: list[bool] = field(default_factory=list)
    frame_steps: list[int] = field(default_factory=list)
    layout: FeatureLayout | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        """``"handle"`` (info truth is a HandleTruth), ``"surface"`` (a ProbeTruth) or other."""
        truth = self.infos[0].get("truth") if self.infos else None
        if isinstance(truth, HandleTruth):
            return "handle"
        if isinstance(truth, ProbeTruth):
            return "surface"
        return "other"

    def observations(self) -> np.ndarray:
        """The observations as one float64 (T + 1, obs_dim) array."""
        return np.asarray(self.obs, dtype=np.float64)

    def block(self, name: str) -> np.ndarray | None:
        """Observation block ``name`` (T + 1, size) by its layout name, ``None`` if absent."""
        if self.layout is None or name not in self.layout:
            return None
        return self.observations()[:, self.layout.slice(name)]

    def title(self) -> str:
        """One line naming env, variant, policy and seed (for figure and video titles)."""
        m = self.meta
        parts = [m.get("env_id", "env"), m.get("variant", ""), f"policy {m.get('policy', '?')}"]
        return " | ".join(p for p in parts if p) + f" | seed {self.seed}"


def handle_samples(ep: Episode, max_assist_force: float | None = None) -> dict[str, np.ndarray]:
    """Per-sensor-sample arrays of an AdmittanceHandle episode (reset sample excluded).

    ``t`` (n,) s; ``position``, ``velocity``, ``acceleration`` (n, 2) from the sensor; ``force``
    the true u_int and ``x_d`` the true desired position (n, 2) from the ground truth;
    ``assist`` (n, 2) N the applied robot force: the sensor's ``assist`` stream when the env
    publishes one, else the step's ``info["u_assist"]``, else the clipped action times
    ``max_assist_force``.
    """
    steps = ep.infos[1:]
    sensors = [SensorBatch.of(i) for i in steps]
    sensor = concatenate(sensors)
    truth = concatenate([HandleTruth.of(i) for i in steps])
    counts = [len(s) for s in sensors]
    if sensor.assist is not None:
        assist = sensor.assist
    elif all("u_assist" in i for i in steps):
        assist = np.repeat(np.array([np.asarray(i["u_assist"], float) for i in steps]), counts, 0)
    else:
        if max_assist_force is None:
            raise ValueError("max_assist_force is needed: the infos carry no applied assist")
        actions = np.clip(np.asarray(ep.actions, dtype=np.float64), -1.0, 1.0)
        assist = np.repeat(actions * max_assist_force, counts, axis=0)
    return {
        "t": sensor.t,
        "position": sensor.position,
        "velocity": sensor.velocity_or_zeros(),
        "acceleration": sensor.acceleration_or_zeros(),
        "force": truth.force_true,
        "x_d": truth.x_d,
        "assist": assist,
    }


def _stack(infos: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    return np.concatenate([np.atleast_2d(np.asarray(i[key], dtype=np.float64)) for i in infos])


def surface_samples(ep: Episode) -> dict[str, np.ndarray]:
    """Per-sensor-sample ground truth of a SlidingProbe/SurfaceForce episode (reset excluded):
    ``t`` (n,) s, true ``force`` (probe on surface, N), ``velocity`` (m/s), ``gap`` (m, < 0 in
    contact), the step's ``normal`` and ``tangent`` (n, 2) repeated per sample."""
    steps = ep.infos[1:]
    truths = [ProbeTruth.of(i) for i in steps]
    truth = concatenate(truths)
    counts = [len(tr) for tr in truths]
    return {
        "t": truth.t,
        "force": truth.force,
        "velocity": truth.velocity,
        "gap": truth.gap,
        "normal": np.repeat(_stack(steps, "surface_normal"), counts, axis=0),
        "tangent": np.repeat(_stack(steps, "surface_tangent"), counts, axis=0),
    }
