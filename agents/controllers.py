"""Scripted controllers with the stable-baselines3 predictor signature.

Every controller implements ``predict(obs, state=None, episode_start=None, deterministic=False)
-> (action, state)`` like an SB3 model, so one evaluation loop scores scripted and trained
policies alike. ``obs`` is one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``; the action
has the matching shape ``(2,)`` or ``(n, 2)`` and lies in [-1, 1]. Controllers with memory (the
finite-difference estimates of the desired motion) reset it when ``episode_start`` is true for
that row; the evaluation loop passes ``episode_start=True`` on the first step of each episode.

Ground-truth hook: :class:`OracleController` needs the simulator's true desired trajectory. It
never reads the env. Instead, the evaluation loop (:func:`agents.evaluate.run_episode`) calls
``policy.observe_info(info)`` with the ``info`` dict of the latest ``reset()``/``step()`` before
every ``predict``. Controllers without a use for it inherit a no-op ``observe_info``.

Sign conventions (see the env docstrings): on AdmittanceHandle ``M_r xdd + D_r xd = u_int +
u_assist`` with ``u_assist = action * max_assist_force`` (N); on SurfaceForce the measured force
is the force applied BY the probe ON the surface, so pressing gives ``f . n < 0`` and the normal
force is ``f_n = -f . n >= 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Observation layout of AdmittanceHandle-v0 and of its HumanIntention wrapper.
HANDLE_POS = slice(0, 2)  # x (m)
HANDLE_VEL = slice(2, 4)  # xdot (m/s)
INTENTION_ERR = slice(6, 8)  # x_hat_d - x (m)

# Observation layout of SlidingProbe/SurfaceForce [p (0-1), v (2-3), f (4-5), target (6-7)] and
# of the SurfacePerception wrapper [normal (8-9), stiffness, friction, bounds (12-13),
# in_contact (14), valid (15)]: the entries the force controller reads.
PROBE_VEL = slice(2, 4)  # velocity (m/s)
PROBE_FORCE = slice(4, 6)  # filtered force applied by the probe on the surface (N)
PERC_NORMAL = slice(8, 10)  # estimated outward unit normal
PERC_STIFFNESS = 10  # estimated series stiffness (N/m)
PERC_VALID = 15  # estimate valid flag (0/1)


def env_config(env: Any) -> dict:
    """The configuration dict of ``env``'s base env (its ``config`` attribute), else ``{}``."""
    base = getattr(env, "unwrapped", env)
    return dict(getattr(base, "config", None) or {})


def _as_batch(obs: Any) -> tuple[np.ndarray, bool]:
    """Return ``obs`` as a float64 (n, obs_dim) array and whether the input was a single obs."""
    arr = np.asarray(obs, dtype=np.float64)
    if arr.ndim == 1:
        return arr[None, :], True
    if arr.ndim != 2:
        raise ValueError(f"obs must have shape (obs_dim,) or (n, obs_dim), got {arr.shape}")
    return arr, False


def _starts(episode_start: Any, n: int) -> np.ndarray:
    """Boolean (n,) array of episode starts (``None`` means no start)."""
    if episode_start is None:
        return np.zeros(n, dtype=bool)
    return np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,)).copy()


class Controller:
    """Base class: SB3-style ``predict`` plus the ``observe_info`` ground-truth hook."""

    def observe_info(self, info: dict) -> None:
        """Receive the latest env ``info`` (called by the evaluation loop). Default: ignore."""

    def predict(
        self,
        obs: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Return ``(action, state)`` for ``obs`` (see the module docstring)."""
        batch, single = _as_batch(obs)
        action = np.clip(self._act(batch, _starts(episode_start, len(batch))), -1.0, 1.0)
        action = action.astype(np.float32)
        return (action[0] if single else action), state

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class PassiveController(Controller):
    """No assistance: pure admittance, the baseline (action 0 for every observation)."""

    def __init__(self, action_dim: int = 2) -> None:
        self.action_dim = action_dim

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        return np.zeros((len(obs), self.action_dim))


@dataclass
class AssistGains:
    """Gains of the intention/oracle assistance law (per axis, SI units).

    ``u_assist = ff * (M_r a_d + D_r v_d) + stiffness (x_d - x) + damping (v_d - xdot)``
    with ``x_d, v_d, a_d`` the (estimated or true) desired position, velocity and acceleration.
    """

    stiffness: float = 50.0  # N/m, compliant pull toward x_d
    damping: float = 0.0  # Ns/m, on the desired-velocity error
    feedforward: float = 0.8  # [-], fraction of the handle dynamics M_r a_d + D_r v_d compensated
    velocity_filter: float = 0.03  # s, low-pass time constant on d(x_d - x)/dt
    acceleration_filter: float = 0.03  # s, low-pass time constant on the desired acceleration
    lookahead: float = 0.005  # s, the action is held for one agent step: aim at its middle


@dataclass
class HandleModel:
    """The handle's admittance parameters the assistance compensates (from the env config)."""

    robot_mass: np.ndarray = field(default_factory=lambda: np.array([2.0, 2.0]))  # kg
    robot_damping: np.ndarray = field(default_factory=lambda: np.array([6.0, 6.0]))  # Ns/m
    max_assist_force: float = 20.0  # N, action 1 maps to this force
    agent_dt: float = 0.01  # s

    @classmethod
    def from_env(cls, env: Any) -> HandleModel:
        """Read the admittance parameters from ``env.unwrapped.config`` (defaults if absent)."""
        cfg = env_config(env)
        default = cls()
        return cls(
            robot_mass=np.broadcast_to(
                np.asarray(cfg.get("robot_mass", default.robot_mass), float), (2,)
            ).copy(),
            robot_damping=np.broadcast_to(
                np.asarray(cfg.get("robot_damping", default.robot_damping), float), (2,)
            ).copy(),
            max_assist_force=float(cfg.get("max_assist_force", default.max_assist_force)),
            agent_dt=float(cfg.get("agent_dt", default.agent_dt)),
        )


class _AssistController(Controller):
    """Shared assistance law; subclasses supply the desired position (and derivatives)."""

    def __init__(self, handle: HandleModel | None = None, gains: AssistGains | None = None) -> None:
        self.handle = handle or HandleModel()
        self.gains = gains or AssistGains()
        self._prev_offset: np.ndarray | None = None
        self._doffset: np.ndarray | None = None
        self._prev_vd: np.ndarray | None = None
        self._ad: np.ndarray | None = None

    def _law(
        self, x: np.ndarray, v: np.ndarray, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray
    ) -> np.ndarray:
        g, h = self.gains, self.handle
        xd_ahead = xd + vd * g.lookahead
        vd_ahead = vd + ad * g.lookahead
        u = (
            g.feedforward * (h.robot_mass * ad + h.robot_damping * vd_ahead)
            + g.stiffness * (xd_ahead - x)
            + g.damping * (vd_ahead - v)
        )
        return u / h.max_assist_force

    def _differentiate(
        self, v: np.ndarray, offset: np.ndarray, starts: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Desired velocity ``v + d(offset)/dt`` and acceleration ``d(v_d)/dt`` (low-passed
        backward differences over agent steps; both derivatives start at 0 on an episode start).

        ``offset`` is ``x_d - x``: differentiating only the small offset and adding the measured
        handle velocity keeps the lag and the noise of the finite difference off the dominant
        part of the desired velocity.
        """
        n = len(v)
        if self._prev_offset is None or self._prev_offset.shape != offset.shape:
            self._prev_offset = offset.copy()
            self._doffset = np.zeros_like(offset)
            self._prev_vd = v.copy()
            self._ad = np.zeros_like(offset)
            starts = np.ones(n, dtype=bool)
        dt, g = self.handle.agent_dt, self.gains
        alpha = dt / (dt + g.velocity_filter)
        beta = dt / (dt + g.acceleration_filter)
        doffset = self._doffset + alpha * ((offset - self._prev_offset) / dt - self._doffset)
        doffset[starts] = 0.0
        vd = v + doffset
        ad = self._ad + beta * ((vd - self._prev_vd) / dt - self._ad)
        ad[starts] = 0.0
        self._prev_offset, self._doffset, self._prev_vd, self._ad = offset.copy(), doffset, vd, ad
        return vd, ad


class IntentionController(_AssistController):
    """Assistance along the HumanIntention estimate of the desired position.

    Needs the HumanIntention observation (14 values): ``x̂_d = x + obs[6:8]``. The desired
    velocity is the measured handle velocity plus the low-passed finite difference of the
    offset ``x̂_d - x``, the desired acceleration the low-passed difference of that velocity
    (time constants ``gains.velocity_filter``, ``gains.acceleration_filter``); the force is the
    :class:`AssistGains` law.
    """

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        if obs.shape[1] < 8:
            raise ValueError(
                "the intention controller needs the HumanIntention observation "
                f"(at least 8 values), got {obs.shape[1]}"
            )
        x, v, offset = obs[:, HANDLE_POS], obs[:, HANDLE_VEL], obs[:, INTENTION_ERR]
        vd, ad = self._differentiate(v, offset, starts)
        return self._law(x, v, x + offset, vd, ad)


#: Oracle defaults: exact derivatives and no estimation noise allow the full feedforward and a
#: stiffer pull than the intention controller can afford on noisy estimates.
ORACLE_GAINS = AssistGains(stiffness=150.0, feedforward=1.0)


class OracleController(_AssistController):
    """The same law with the simulator's TRUE desired trajectory: the upper bound.

    The truth arrives only through :meth:`observe_info` (``info["x_d"]``, ``info["xdot_d"]``,
    ``info["xddot_d"]``), called by the evaluation loop; works on a single env. Default gains:
    :data:`ORACLE_GAINS`.
    """

    def __init__(self, handle: HandleModel | None = None, gains: AssistGains | None = None) -> None:
        super().__init__(handle, gains or ORACLE_GAINS)
        self._truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def observe_info(self, info: dict) -> None:
        """Store the true ``x_d``, ``xdot_d``, ``xddot_d`` (m, m/s, m/s²) from ``info``."""
        self._truth = tuple(
            np.asarray(info[k], dtype=np.float64)[None, :] for k in ("x_d", "xdot_d", "xddot_d")
        )

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        if self._truth is None:
            raise RuntimeError(
                "OracleController needs observe_info(info) before predict(); "
                "use agents.evaluate.run_episode"
            )
        xd, vd, ad = self._truth
        return self._law(obs[:, HANDLE_POS], obs[:, HANDLE_VEL], xd, vd, ad)


@dataclass
class SurfaceForceGains:
    """Gains of :class:`SurfaceForceController` (SI units)."""

    bandwidth: float = 15.0  # rad/s, closed-loop bandwidth of the normal-force integrator
    approach_speed: float = 0.01  # m/s, target speed toward the surface before contact
    max_normal_speed: float = 0.05  # m/s, cap on the target's normal speed in contact
    speed_gain: float = 2.0  # [-], target speed correction per unit tangential-speed error
    contact_force: float = 0.2  # N, measured normal force that latches the contact phase
    rigid_ratio: float = 0.95  # κ̂ >= rigid_ratio * K_v is treated as a rigid surface
    normal_smoothing: float = 0.3  # [-], weight of each new valid normal estimate


@dataclass
class ProbeModel:
    """Task and probe parameters the force controller needs (from the SurfaceForce config)."""

    force_setpoint: float = 1.0  # N
    speed_setpoint: float = 0.02  # m/s along +t
    p_gain: float = 200.0  # N/m, PD stiffness of the probe controller
    target_speed: float = 0.1  # m/s per unit action
    agent_dt: float = 0.01  # s
    finger_stiffness: float = 700.0  # N/m, the perception's virtual soft finger K_v

    @classmethod
    def from_env(cls, env: Any) -> ProbeModel:
        """Read the parameters from ``env.unwrapped.config`` (defaults if absent)."""
        cfg = env_config(env)
        return cls(**{k: float(cfg[k]) for k in cls.__dataclass_fields__ if k in cfg})


class SurfaceForceController(Controller):
    """Normal-force regulation while sliding, on the SurfacePerception observation (16 values).

    The normal ``n̂`` is the perception's estimate, exponentially smoothed over the steps where it
    is ``valid`` (weight ``normal_smoothing``) and held in between; before the first valid
    estimate, the direction of the measured force in contact, and the world vertical in free
    space. ``K_eff`` (below) is likewise held from the last valid stiffness. The action is the PD
    target velocity ``(Δz n̂ + Δs t̂) / (target_speed dt)`` (clipped) that moves the observed
    target by ``Δz`` along n̂ and ``Δs`` along t̂ this step, so the integrators live in the
    target itself and cannot wind up. Each step:

    - before contact (measured ``f_n = -n̂ . f < contact_force``): ``X`` moves toward the surface
      at ``approach_speed``;
    - in contact: integral force control ``Δz = -bandwidth dt (f_ref - f_n) / K_eff`` along n̂,
      where ``K_eff = P k_s / (P + k_s)`` is the target-to-force gain of the PD spring ``P`` in
      series with the surface stiffness ``k_s = κ̂ K_v / (K_v - κ̂)`` recovered from the
      perception's series stiffness κ̂ (rigid, or no valid estimate: ``K_eff = P``, the largest
      gain, so the loop never exceeds the set bandwidth), and ``Δs = (v_ref + speed_gain
      (v_ref - v_t)) dt`` along t̂ (friction is overcome by the lead this integrator builds).
    """

    def __init__(
        self, probe: ProbeModel | None = None, gains: SurfaceForceGains | None = None
    ) -> None:
        self.probe = probe or ProbeModel()
        self.gains = gains or SurfaceForceGains()
        self._normal: np.ndarray | None = None
        self._contact: np.ndarray | None = None
        self._have_estimate: np.ndarray | None = None
        self._k_eff: np.ndarray | None = None

    @classmethod
    def from_env(cls, env: Any, gains: SurfaceForceGains | None = None) -> SurfaceForceController:
        """A controller with the env's task parameters."""
        return cls(ProbeModel.from_env(env), gains)

    def plant_gain(self, stiffness: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Target-to-normal-force gain ``K_eff`` (N/m) from the estimated series stiffness."""
        pr, g = self.probe, self.gains
        kv = pr.finger_stiffness
        soft = valid & (stiffness > 0) & (stiffness < g.rigid_ratio * kv)
        k_s = np.where(soft, stiffness * kv / np.maximum(kv - stiffness, 1e-9), np.inf)
        return np.where(soft, pr.p_gain * k_s / (pr.p_gain + np.where(soft, k_s, 1.0)), pr.p_gain)

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        if obs.shape[1] < 16:
            raise ValueError(
                "the surface_force controller needs the SurfacePerception observation "
                f"(16 values), got {obs.shape[1]}"
            )
        pr, g = self.probe, self.gains
        n = len(obs)
        force, vel = obs[:, PROBE_FORCE], obs[:, PROBE_VEL]
        valid = obs[:, PERC_VALID] > 0.5
        if self._normal is None or len(self._normal) != n:
            starts = np.ones(n, dtype=bool)
            self._normal = np.tile([0.0, 1.0], (n, 1))
            self._contact = np.zeros(n, dtype=bool)
            self._have_estimate = np.zeros(n, dtype=bool)
            self._k_eff = np.full(n, pr.p_gain)
        self._normal[starts] = [0.0, 1.0]
        self._contact[starts] = False
        self._have_estimate[starts] = False
        self._k_eff[starts] = pr.p_gain

        # Normal: smoothed valid perception estimates, held while the estimate is not valid;
        # before the first valid one, the measured force direction in contact.
        fmag = np.linalg.norm(force, axis=1)
        est = obs[:, PERC_NORMAL]
        est = est / np.maximum(np.linalg.norm(est, axis=1), 1e-12)[:, None]
        est[est[:, 1] < 0] *= -1.0  # outward normal of a surface below the probe: n_y > 0
        first = valid & ~self._have_estimate
        blend = valid & self._have_estimate
        self._normal[first] = est[first]
        mixed = self._normal[blend] + g.normal_smoothing * (est[blend] - self._normal[blend])
        self._normal[blend] = mixed / np.linalg.norm(mixed, axis=1)[:, None]
        use_force = ~self._have_estimate & ~valid & self._contact & (fmag > g.contact_force)
        self._normal[use_force] = -force[use_force] / fmag[use_force][:, None]
        self._normal[self._normal[:, 1] < 0] *= -1.0
        self._have_estimate |= valid
        self._k_eff[valid] = self.plant_gain(obs[valid, PERC_STIFFNESS], valid[valid])
        nrm = self._normal
        tan = np.stack([nrm[:, 1], -nrm[:, 0]], axis=1)  # +x-ish tangent, (t, n) right-handed

        f_n = -np.sum(nrm * force, axis=1)
        v_t = np.sum(tan * vel, axis=1)
        self._contact |= f_n > g.contact_force
        dt = pr.agent_dt
        dz_force = -g.bandwidth * dt * (pr.force_setpoint - f_n) / self._k_eff
        dz_force = np.clip(dz_force, -g.max_normal_speed * dt, g.max_normal_speed * dt)
        dz = np.where(self._contact, dz_force, -g.approach_speed * dt)
        ds = np.where(
            self._contact,
            (pr.speed_setpoint + g.speed_gain * (pr.speed_setpoint - v_t)) * dt,
            0.0,
        )
        step = nrm * dz[:, None] + tan * ds[:, None]  # desired target motion this step (m)
        return step / (pr.target_speed * dt)
