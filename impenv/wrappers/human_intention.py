"""``HumanIntention``: append the impedance-GP estimate of the human's intention to observations."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from impenv.contracts import SensorBatch, observation_layout
from impenv.envs.excitation import EXCITATION_DEFAULTS
from impenv.estimators.gp.estimator import MODELS, IntentionEstimator

__all__ = ["FEATURES", "UPDATE_MODES", "HumanIntention"]

UPDATE_MODES = ("online", "first_repetition", "frozen")
#: names of the appended observation blocks (d entries each), in order
FEATURES = ("intention_error", "intention_std", "force_prediction", "force_prediction_std")


class HumanIntention(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Feeds ``info["sensor"]`` to an :class:`IntentionEstimator` and appends its estimates.

    Works on any env whose ``reset``/``step`` infos carry the sensor contract
    ``info["sensor"]``: float64 ``t`` (n,) s, ``position`` (n, d) m, ``velocity`` (n, d) m/s,
    ``force`` (n, d) N (the force the human applies to the handle) and optionally
    ``acceleration`` (n, d) m/s² (zeros if absent). Every ``stride``-th sensor sample (counted
    across steps from the reset sample) updates the estimator; the estimates are evaluated at
    the step's last sensor sample.

    **Observation space**: the env's ``Box`` followed by ``4·d`` float32 entries (d = 2 for the
    AdmittanceHandle), clipped to the bounds below:

    | index (after the env's n) | observation                  | min         | max        | unit |
    |---------------------------|------------------------------|-------------|------------|------|
    | n + 0 … n + d − 1         | x̂_d − x (desired − handle)   | −max_offset | max_offset | m    |
    | n + d … n + 2d − 1        | std of x̂_d                   | 0           | max_offset | m    |
    | n + 2d … n + 3d − 1       | û_int (predicted force)       | −max_force  | max_force  | N    |
    | n + 3d … n + 4d − 1       | std of û_int (latent)         | 0           | max_force  | N    |

    ``observation_layout`` (:class:`impenv.contracts.FeatureLayout`) extends the env's layout by
    the blocks ``intention_error``, ``intention_std``, ``force_prediction`` and
    ``force_prediction_std``; consumers index by these names.

    With ``model="naive"`` (no desired trajectory) the two x̂_d blocks are 0. Non-finite
    estimates (only possible for non-finite sensor data) are reported as 0.

    **Probing and identification** (``impedance="identify"``, or ``split_excitation=True`` with
    given priors): every sensor sample goes to the estimator with the env's known probing
    force ``SensorBatch.excitation`` (zeros when absent; enable it on the AdmittanceHandle with
    the config key ``excitation``); the estimator identifies the hand from the excitation
    response, runs its GP on the slow stream and absorbs every ``stride``-th sample into the
    GP. The estimates are evaluated at the estimator's slow state (``last_state``); ``x̂_d − x``
    is relative to the measured handle position. The sample period and the robot admittance
    (``dt``, ``robot_mass``, ``robot_damping``) default to the env's ``config`` (``physics_dt``,
    ``robot_mass``, ``robot_damping``) when it has one. With ``impedance="identify"`` the
    identifier's ``band`` and ``period`` (``identifier_kwargs``) default to the env's
    ``config["excitation"]`` as it stands at construction: its band (Hz), and its ``period``
    (s) when set (excitation lines midway between the task's harmonics; the identifier then
    differences over that period, which cancels the periodic intention force). The identifier
    also gets ``posture=True`` (M, D, K affine in the handle position: an arm's impedance
    changes along the path; ``"quadratic"`` fits a curved K better over a long excited run,
    but over a short probing phase it can report a valid estimate far off) and
    ``coupling=(grasp_stiffness, grasp_damping)`` (the env's grasp spring-damper in series with
    the hand). Keys given in ``identifier_kwargs`` win (``{"period": None}``: no
    differencing).

    **Copies**: ``pickle`` / ``copy.deepcopy`` copy the estimator's state (compactly: derived
    sparse-GP matrices are rebuilt on load), so a copy of a wrapped env that copies faithfully
    continues bit-identically.

    Args:
        env: the env to wrap (``Box`` observations).
        model: ``"impedance"`` or ``"naive"`` (ignored when ``estimator`` is given).
        update: ``"online"`` (every used sample), ``"first_repetition"`` (samples with path
            phase < ``until_phase`` from ``info["path_phase"]``/``info["path_duration"]``, or
            with t < ``until_time`` s if given) or ``"frozen"`` (never; needs ``estimator``).
        stride: use every ``stride``-th sensor sample (1 = all, 10 = 100 Hz at 1 kHz). The
            default 10 is deliberate: consecutive 1 kHz samples carry strongly correlated
            (low-pass neural) noise that the GP's white-noise model over-trusts, so absorbing
            every sample makes x̂_d worse, at ten times the cost
            (``benchmarks/impedance_gp.py`` compares strides).
        estimator: a (pre-fitted) estimator to use instead of a new one.
        reset_estimator: forget the estimator's data on every ``reset`` (never in "frozen").
        until_phase, until_time: end of the "first_repetition" updates (phase, finite > 0,
            or s).
        max_offset, max_force: observation bounds (m, N).
        **estimator_kwargs: passed to :class:`IntentionEstimator` (e.g. ``mu_k``, ``theta``;
            ``mu_k`` may be a (d, d) matrix for a coupled hand impedance such as the two-link
            arm's, whose Cartesian stiffness has off-diagonal terms ≈ −0.45 × the diagonal).
    """

    def __init__(
        self,
        env: gym.Env,
        model: str = "impedance",
        update: str = "online",
        stride: int = 10,
        estimator: IntentionEstimator | None = None,
        reset_estimator: bool = True,
        until_phase: float = 1.0,
        until_time: float | None = None,
        max_offset: float = 0.3,
        max_force: float = 500.0,
        **estimator_kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            model=model,
            update=update,
            stride=stride,
            estimator=estimator,
            reset_estimator=reset_estimator,
            until_phase=until_phase,
            until_time=until_time,
            max_offset=max_offset,
            max_force=max_force,
            **estimator_kwargs,
        )
        gym.ObservationWrapper.__init__(self, env)
        if update not in UPDATE_MODES:
            raise ValueError(f"update must be one of {UPDATE_MODES}, got {update!r}")
        if estimator is None and model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        if update == "frozen" and estimator is None:
            raise ValueError("update='frozen' needs a pre-fitted estimator (estimator=...)")
        if not (isinstance(stride, int | np.integer) and stride >= 1):
            raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
        for name, v in (("max_offset", max_offset), ("max_force", max_force)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite value > 0, got {v!r}")
        if not (np.isfinite(until_phase) and until_phase > 0):
            raise ValueError(f"until_phase must be a finite value > 0, got {until_phase!r}")
        if until_time is not None and not np.isfinite(until_time):
            raise ValueError(f"until_time must be finite or None, got {until_time!r}")
        base = env.observation_space
        if not isinstance(base, spaces.Box) or len(base.shape) != 1:
            raise ValueError("HumanIntention needs a 1-D Box observation space")
        if estimator is None:
            estimator_kwargs = _probing_defaults(env, stride, estimator_kwargs)
            estimator = IntentionEstimator(model=model, **estimator_kwargs)
        self.estimator = estimator
        d = self.estimator.dim
        self.update_mode = update
        self.stride = int(stride)
        self.reset_estimator = bool(reset_estimator) and update != "frozen"
        self.until_phase = float(until_phase)
        self.until_time = None if until_time is None else float(until_time)
        self.max_offset = float(max_offset)
        self.max_force = float(max_force)
        zeros = np.zeros(d, dtype=np.float32)
        off, frc = np.full(d, max_offset, np.float32), np.full(d, max_force, np.float32)
        self._low = np.concatenate([-off, zeros, -frc, zeros])
        self._high = np.concatenate([off, off, frc, frc])
        self.observation_space = spaces.Box(
            np.concatenate([base.low.astype(np.float32), self._low]),
            np.concatenate([base.high.astype(np.float32), self._high]),
            dtype=np.float32,
        )
        self.observation_layout = observation_layout(env, base.shape[0]).extend(
            (name, d) for name in FEATURES
        )
        self._count = 0
        self._features = np.zeros(4 * d, dtype=np.float32)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if self.reset_estimator:
            self.estimator.reset()
        self._count = 0
        self._consume(info)
        return self.observation(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._consume(info)
        return self.observation(obs), reward, terminated, truncated, info

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """The env's observation followed by the latest estimate features (see class doc)."""
        return np.concatenate([np.asarray(observation, dtype=np.float32), self._features])

    # ------------------------------------------------------------------ internals
    def _consume(self, info: dict[str, Any]) -> None:
        sensor = SensorBatch.of(info)
        t = sensor.t
        n = t.shape[0]
        if n == 0:
            return
        d = self.estimator.dim
        if sensor.dim != d:
            raise ValueError(f"info['sensor'] has {sensor.dim} axes, the estimator has dim={d}")
        x, u = sensor.position, sensor.force
        v, a = sensor.velocity_or_zeros(), sensor.acceleration_or_zeros()
        if self.estimator.split_excitation:
            self._consume_all(info, sensor, x, v, a, u, t)
            return
        first = (-self._count) % self.stride
        used = np.arange(first, n, self.stride)
        self._count += n
        if self.update_mode != "frozen":
            if self.update_mode == "first_repetition":
                used = used[self._before_limit(info, t)[used]]
            est = self.estimator
            for k in used:
                est.update(x[k], v[k], a[k], u[k], t=t[k])
        self._features = self._estimate(x[-1], v[-1], a[-1], t[-1])

    def _consume_all(self, info, sensor, x, v, a, u, t) -> None:
        """Probing mode: every sample (in order) through the estimator's split/identifier."""
        n = t.shape[0]
        self._count += n
        keep = n
        if self.update_mode == "frozen":
            keep = 0
        elif self.update_mode == "first_repetition":
            keep = int(np.count_nonzero(self._before_limit(info, t)))  # a prefix in time
        est = self.estimator
        if keep:
            e = sensor.excitation_or_zeros()
            est.update_batch(
                x[:keep], v[:keep], a[:keep], u[:keep], t=t[:keep], excitation=e[:keep]
            )
        state = est.last_state if keep == n else None
        if state is None:  # not fed now: the measured state
            self._features = self._estimate(x[-1], v[-1], a[-1], t[-1])
        else:
            self._features = self._estimate(*state, x_ref=x[-1])

    def _before_limit(self, info: dict[str, Any], t: np.ndarray) -> np.ndarray:
        if self.until_time is not None:
            return t < self.until_time
        if "path_phase" not in info or "path_duration" not in info:
            raise ValueError(
                "update='first_repetition' needs info['path_phase'] and info['path_duration'] "
                "or until_time=..."
            )
        phase = float(info["path_phase"]) - (t[-1] - t) / float(info["path_duration"])
        return phase < self.until_phase

    def _estimate(
        self, x: np.ndarray, v: np.ndarray, a: np.ndarray, t: float, x_ref: np.ndarray | None = None
    ) -> np.ndarray:
        est = self.estimator
        d = est.dim
        tt = np.array([t])
        x_ref = x if x_ref is None else x_ref
        fm, fv = est.predict_force(x[None], v[None], a[None], t=tt)
        if est.has_intention:
            dm, dv = est.predict_desired(x[None], v[None], t=tt)
            off, off_std = dm[0] - x_ref, np.sqrt(np.maximum(dv[0], 0.0))
        else:
            off, off_std = np.zeros(d), np.zeros(d)
        feats = np.concatenate([off, off_std, fm[0], np.sqrt(np.maximum(fv[0], 0.0))])
        feats = np.nan_to_num(feats, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(feats, self._low, self._high).astype(np.float32)


def _probing_defaults(env: gym.Env, stride: int, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Estimator arguments for probing (identify / split): the sample period and the robot
    admittance from the env's ``config`` where present, the GP every ``stride`` samples."""
    probing = kwargs.get("impedance") == "identify" or bool(kwargs.get("split_excitation"))
    if not probing:
        return kwargs
    out = dict(kwargs)
    try:
        cfg = env.get_wrapper_attr("config")
    except AttributeError:
        cfg = None
    if isinstance(cfg, dict):
        for key, name in (("dt", "physics_dt"), ("robot_mass", "robot_mass")):
            if name in cfg:
                out.setdefault(key, cfg[name])
        if "robot_damping" in cfg:
            out.setdefault("robot_damping", cfg["robot_damping"])
        excitation = cfg.get("excitation")
        if isinstance(excitation, Mapping) and out.get("impedance") == "identify":
            spec = {**EXCITATION_DEFAULTS, **excitation}
            ident = dict(out.get("identifier_kwargs") or {})
            ident.setdefault("band", tuple(float(f) for f in spec["band"]))
            if spec["period"] is not None:
                ident.setdefault("period", float(spec["period"]))
            ident.setdefault("posture", True)
            if "grasp_stiffness" in cfg and "grasp_damping" in cfg:
                coupling = (float(cfg["grasp_stiffness"]), float(cfg["grasp_damping"]))
                ident.setdefault("coupling", coupling)
            out["identifier_kwargs"] = ident
    out.setdefault("gp_every", int(stride))
    return out
