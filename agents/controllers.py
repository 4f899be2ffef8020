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

Observation layouts: controllers never index observations by number. They look their blocks up
by name in the env's :class:`impenv.contracts.FeatureLayout` (``from_env(env)`` reads
``observation_layout(env)``; direct construction takes ``layout=`` and defaults to the standard
stacks :data:`INTENTION_LAYOUT` / :data:`PERCEPTION_LAYOUT`), so a wrapper that adds or moves
blocks cannot silently shift what they read. Env constants (assist force scale, admittance, PD
gain, set points) come from the env's ``config`` on top of its ``default_config()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from scipy.linalg import expm

from impenv.contracts import FeatureLayout, observation_layout
from impenv.envs.admittance_handle import OBSERVATION_LAYOUT as HANDLE_LAYOUT
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.sliding_probe import OBSERVATION_LAYOUT as PROBE_LAYOUT
from impenv.envs.surface_force import SurfaceForceEnv
from impenv.wrappers.human_intention import FEATURES as INTENTION_FEATURES
from impenv.wrappers.surface_perception import FEATURES as PERCEPTION_FEATURES

#: Layout of AdmittanceHandle + HumanIntention (d = 2): the default of IntentionController.
INTENTION_LAYOUT = HANDLE_LAYOUT.extend((name, 2) for name in INTENTION_FEATURES)
#: Layout of SurfaceForce + SurfacePerception (d = 2): the default of SurfaceForceController.
PERCEPTION_LAYOUT = PROBE_LAYOUT.extend(
    (name, 2 if size is None else size) for name, size in PERCEPTION_FEATURES
)


def env_config(env: Any) -> dict:
    """The configuration dict of ``env``'s base env (its ``config`` attribute), else ``{}``."""
    base = getattr(env, "unwrapped", env)
    return dict(getattr(base, "config", None) or {})


def env_constants(env: Any) -> dict:
    """``env``'s configuration on top of its class's ``default_config()`` (either may be absent).

    The controllers read the env's constants (assist force scale, admittance, PD gains, set
    points) from here, so that a changed env default never leaves a stale copy behind.
    """
    base = getattr(env, "unwrapped", env)
    default = getattr(type(base), "default_config", None)
    return {**(default() if callable(default) else {}), **env_config(env)}


def _resolve_layout(
    layout: FeatureLayout, needs: dict[str, int], who: str, hint: str
) -> dict[str, slice]:
    """Slices of the blocks ``needs`` (name -> size) in ``layout``; ``ValueError`` naming the
    missing or mis-sized blocks otherwise."""
    if not isinstance(layout, FeatureLayout):
        raise TypeError(f"layout must be an impenv.contracts.FeatureLayout, got {layout!r}")
    missing = [n for n in needs if n not in layout]
    if missing:
        raise ValueError(
            f"the {who} controller needs the observation blocks {missing} ({hint}); the "
            f"observation has {list(layout.names)}"
        )
    out = {}
    for name, size in needs.items():
        sl = layout.slice(name)
        if sl.stop - sl.start != size:
            raise ValueError(
                f"the {who} controller needs block {name!r} of size {size}, got "
                f"{sl.stop - sl.start}"
            )
        out[name] = sl
    return out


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
    """Base class: SB3-style ``predict`` plus the ``observe_info`` ground-truth hook.

    Subclasses that read observation blocks set ``self.layout`` (a :class:`FeatureLayout`) and
    ``_hint`` (what the observation should be); ``predict`` then rejects observations of
    another width.
    """

    layout: FeatureLayout | None = None
    _hint = ""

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
        if self.layout is not None and batch.shape[1] != self.layout.size:
            raise ValueError(
                f"{type(self).__name__} expects observations of {self.layout.size} values "
                f"(blocks {list(self.layout.names)}; {self._hint}), got {batch.shape[1]}"
            )
        action = np.clip(self._act(batch, _starts(episode_start, len(batch))), -1.0, 1.0)
        action = action.astype(np.float32)
        return (action[0] if single else action), state

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class PassiveController(Controller):
    """No assistance: pure admittance, the baseline (action 0 for every observation)."""

    def __init__(self, action_dim: int = 2) -> None:
        self.action_dim = action_dim

    @classmethod
    def from_env(cls, env: Any) -> PassiveController:
        """Zero actions of ``env``'s action size."""
        return cls(int(np.prod(env.action_space.shape)))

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


def _handle_default(key: str) -> Any:
    """A default factory reading ``AdmittanceHandleEnv.default_config()[key]``."""

    def make() -> Any:
        value = AdmittanceHandleEnv.default_config()[key]
        if key.startswith("robot_"):
            return np.broadcast_to(np.asarray(value, float), (2,)).copy()
        return float(value)

    return make


@dataclass
class HandleModel:
    """The handle's admittance parameters the assistance compensates (SI units, per axis).

    Defaults are ``AdmittanceHandleEnv.default_config()``'s; :meth:`from_env` reads a live env.
    """

    robot_mass: np.ndarray = field(default_factory=_handle_default("robot_mass"))  # kg
    robot_damping: np.ndarray = field(default_factory=_handle_default("robot_damping"))  # Ns/m
    max_assist_force: float = field(default_factory=_handle_default("max_assist_force"))  # N
    agent_dt: float = field(default_factory=_handle_default("agent_dt"))  # s

    @classmethod
    def from_config(cls, cfg: dict) -> HandleModel:
        """From an AdmittanceHandle configuration dict; ``ValueError`` naming missing keys."""
        keys = ("robot_mass", "robot_damping", "max_assist_force", "agent_dt")
        missing = [k for k in keys if k not in cfg]
        if missing:
            raise ValueError(
                f"the env configuration lacks {missing}: the assistance needs the "
                "AdmittanceHandle admittance parameters"
            )
        return cls(
            robot_mass=np.broadcast_to(np.asarray(cfg["robot_mass"], float), (2,)).copy(),
            robot_damping=np.broadcast_to(np.asarray(cfg["robot_damping"], float), (2,)).copy(),
            max_assist_force=float(cfg["max_assist_force"]),
            agent_dt=float(cfg["agent_dt"]),
        )

    @classmethod
    def from_env(cls, env: Any) -> HandleModel:
        """Read the admittance parameters from ``env`` (:func:`env_constants`)."""
        return cls.from_config(env_constants(env))


class _AssistController(Controller):
    """Shared assistance law; subclasses supply the desired position (and derivatives)."""

    #: blocks read (name -> size), the default layout and what the observation should be
    NEEDS: dict[str, int] = {"position": 2, "velocity": 2}  # noqa: RUF012  (class constant)
    DEFAULT_LAYOUT = HANDLE_LAYOUT
    _hint = "the AdmittanceHandle observation"

    def __init__(
        self,
        handle: HandleModel | None = None,
        gains: AssistGains | None = None,
        layout: FeatureLayout | None = None,
    ) -> None:
        self.handle = handle or HandleModel()
        self.gains = gains or AssistGains()
        self.layout = self.DEFAULT_LAYOUT if layout is None else layout
        self._slices = _resolve_layout(self.layout, self.NEEDS, self._who(), self._hint)
        self._prev_offset: np.ndarray | None = None
        self._doffset: np.ndarray | None = None
        self._prev_vd: np.ndarray | None = None
        self._ad: np.ndarray | None = None

    @classmethod
    def _who(cls) -> str:
        return cls.__name__.removesuffix("Controller").lower()

    @classmethod
    def from_env(cls, env: Any, gains: AssistGains | None = None) -> _AssistController:
        """A controller with ``env``'s admittance constants and observation layout."""
        return cls(HandleModel.from_env(env), gains, observation_layout(env))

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

    Reads the blocks ``position``, ``velocity`` and ``intention_error`` (``x̂_d - x``) of the
    HumanIntention observation: ``x̂_d = x + intention_error``. The desired
    velocity is the measured handle velocity plus the low-passed finite difference of the
    offset ``x̂_d - x``, the desired acceleration the low-passed difference of that velocity
    (time constants ``gains.velocity_filter``, ``gains.acceleration_filter``); the force is the
    :class:`AssistGains` law.
    """

    NEEDS: dict[str, int] = {"position": 2, "velocity": 2, "intention_error": 2}  # noqa: RUF012
    DEFAULT_LAYOUT = INTENTION_LAYOUT
    _hint = "the HumanIntention-wrapped AdmittanceHandle observation"

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        sl = self._slices
        x, v = obs[:, sl["position"]], obs[:, sl["velocity"]]
        offset = obs[:, sl["intention_error"]]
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

    def __init__(
        self,
        handle: HandleModel | None = None,
        gains: AssistGains | None = None,
        layout: FeatureLayout | None = None,
    ) -> None:
        super().__init__(handle, gains or ORACLE_GAINS, layout)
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
        sl = self._slices
        return self._law(obs[:, sl["position"]], obs[:, sl["velocity"]], xd, vd, ad)


@dataclass
class ObserverGains:
    """Gains of the impedance-observer assistance law (per axis, SI units).

    ``u_assist = feedforward (M_r â_d + D_r v̂_d) + stiffness ê + damping dê/dt`` with
    ``ê = x̂_d − x`` from :class:`HandObserver`, ``v̂_d = ẋ + dê/dt`` and ``â_d`` the low-passed
    backward difference of ``v̂_d`` over agent steps.
    """

    stiffness: float = 150.0  # N/m, pull toward x̂_d
    damping: float = 10.0  # Ns/m, on dê/dt = v̂_d − ẋ
    feedforward: float = 1.0  # [-], fraction of the handle dynamics M_r â_d + D_r v̂_d compensated
    acceleration_filter: float = 0.005  # s, low-pass time constant on the desired acceleration

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise ValueError(f"observer gain {f.name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"observer gain {f.name} must be finite and >= 0, got {value!r}")


#: smallest eigenvalues (kg, Ns/m, N/m) of the hand matrices the observer accepts
OBSERVER_FLOORS = (0.05, 0.0, 1.0)


def _sym_floor(mat: np.ndarray, floor: float) -> np.ndarray:
    """Symmetric part of ``mat`` with its eigenvalues raised to ``floor``."""
    sym = 0.5 * (mat + mat.T)
    w, v = np.linalg.eigh(sym)
    return (v * np.maximum(w, floor)) @ v.T


class HandObserver:
    """The human's offset ``e = x_d − x`` from the measured force through the hand model.

    The hand's impedance ``M ë + D ė + K e = u`` (``u`` the force the human applies to the
    handle, N; (d, d) matrices kg, Ns/m, N/m) read as a filter from ``u`` to ``e``: a stable
    second-order system, so ``e`` follows from the force history without differentiating
    anything (the excitation response is part of ``e`` and of ``u`` alike, so ``x + e`` stays
    the slow desired position). Discretised exactly for a force held over each period ``dt``
    (zero-order hold, matrix exponential); state ``[e, ė]`` per row of a batch.
    """

    def __init__(self, dt: float) -> None:
        self.dt = float(dt)
        self.matrices: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.state: np.ndarray | None = None

    def set_impedance(self, mass: Any, damping: Any, stiffness: Any) -> None:
        """Use hand matrices (d, d) (symmetrised, eigenvalues floored at
        :data:`OBSERVER_FLOORS`) from the next :meth:`step` on; the state is kept."""
        mats = tuple(
            _sym_floor(np.atleast_2d(np.asarray(m, dtype=np.float64)), f)
            for m, f in zip((mass, damping, stiffness), OBSERVER_FLOORS, strict=True)
        )
        d = mats[0].shape[0]
        if any(m.shape != (d, d) or not np.all(np.isfinite(m)) for m in mats):
            raise ValueError("the hand matrices must be finite and of one shape (d, d)")
        m_inv = np.linalg.inv(mats[0])
        aug = np.zeros((3 * d, 3 * d))
        aug[:d, d : 2 * d] = np.eye(d)
        aug[d : 2 * d, :d] = -m_inv @ mats[2]
        aug[d : 2 * d, d : 2 * d] = -m_inv @ mats[1]
        aug[d : 2 * d, 2 * d :] = m_inv
        phi = expm(aug * self.dt)
        self._a, self._b = phi[: 2 * d, : 2 * d], phi[: 2 * d, 2 * d :]
        self._compliance = np.linalg.inv(mats[2])
        self.matrices = mats

    def start(self, force: np.ndarray, rows: np.ndarray | None = None) -> None:
        """(Re)start ``rows`` (boolean (n,); None: all, n new rows) at the quasi-static offset
        ``K⁻¹ u`` at rest for the forces (n, d)."""
        e = force @ self._compliance.T
        fresh = np.concatenate([e, np.zeros_like(e)], axis=1)
        if rows is None or self.state is None or self.state.shape != fresh.shape:
            self.state = fresh
        else:
            self.state[rows] = fresh[rows]

    def offset(self) -> tuple[np.ndarray, np.ndarray]:
        """The current ``e`` (m) and ``ė`` (m/s), (n, d) each."""
        d = self.state.shape[1] // 2
        return self.state[:, :d].copy(), self.state[:, d:].copy()

    def step(self, force: np.ndarray) -> None:
        """Advance every row one period with the forces (n, d) N."""
        self.state = self.state @ self._a.T + force @ self._b.T


class ImpedanceObserverController(_AssistController):
    """Assistance along the desired position observed through a hand impedance model.

    Reads the blocks ``velocity`` and ``force`` (the measured interaction force).
    ``x̂_d = x + ê`` with ``ê`` from :class:`HandObserver` driven by the measured force; the
    action is the :class:`ObserverGains` law. The hand matrices are ``impedance`` (default: the
    estimator's default priors 3 kg, 15 Ns/m, 300 N/m per axis) unless ``source`` is given: an
    :class:`~impenv.estimators.gp.IntentionEstimator` with ``impedance="identify"`` (the
    HumanIntention wrapper's), whose identified impedance replaces them as soon as its estimate
    is valid and is kept (latest valid estimate) until the next episode start.

    Attributes: ``identified`` (whether the matrices in use are identified) and
    ``identified_at`` (episode time, s, of the first valid identification; None before).
    """

    NEEDS: dict[str, int] = {"velocity": 2, "force": 2}  # noqa: RUF012
    DEFAULT_LAYOUT = HANDLE_LAYOUT

    def __init__(
        self,
        handle: HandleModel | None = None,
        gains: ObserverGains | None = None,
        layout: FeatureLayout | None = None,
        impedance: tuple[Any, Any, Any] | None = None,
        source: Any = None,
    ) -> None:
        super().__init__(handle, AssistGains(), layout)
        self.observer_gains = gains or ObserverGains()
        if source is not None and getattr(source, "impedance", None) != "identify":
            raise ValueError(
                "source must be an IntentionEstimator with impedance='identify' (the "
                "HumanIntention wrapper's estimator), got " + type(source).__name__
            )
        self.source = source
        eye = np.eye(2)
        self.prior = impedance if impedance is not None else (3.0 * eye, 15.0 * eye, 300.0 * eye)
        self.observer = HandObserver(self.handle.agent_dt)
        self.observer.set_impedance(*self.prior)
        self._steps = 0
        self.identified = False
        self.identified_at: float | None = None
        self._used: Any = None

    @classmethod
    def from_env(cls, env: Any, gains: ObserverGains | None = None) -> ImpedanceObserverController:
        """A controller with ``env``'s admittance constants and layout; ``source`` is the
        HumanIntention estimator of ``env`` when it identifies the impedance."""
        try:
            est = env.get_wrapper_attr("estimator")
        except AttributeError:
            est = None
        source = est if getattr(est, "impedance", None) == "identify" else None
        return cls(HandleModel.from_env(env), gains, observation_layout(env), source=source)

    def _refresh(self) -> None:
        """Adopt a new valid identified impedance of ``source`` (kept while invalid)."""
        est = self.source.impedance_estimate if self.source is not None else None
        if est is None or not est.valid or est is self._used:
            return
        self._used = est
        mats = (est.mass, est.damping, est.stiffness)
        if not all(np.all(np.isfinite(m)) for m in mats):
            return
        self.observer.set_impedance(*mats)
        if not self.identified:
            self.identified, self.identified_at = True, self._steps * self.handle.agent_dt

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        sl, g, h = self._slices, self.observer_gains, self.handle
        v, u = obs[:, sl["velocity"]], obs[:, sl["force"]]
        state = self.observer.state
        if state is None or state.shape[0] != len(obs):
            starts = np.ones(len(obs), dtype=bool)
        if starts.any():  # a new episode: back to the prior (the wrapper's estimator resets too)
            self._steps, self.identified, self.identified_at, self._used = 0, False, None, None
            self.observer.set_impedance(*self.prior)
        else:
            self._steps += 1
            self._refresh()
        if starts.all():
            self.observer.start(u)
            self._prev_vd, self._ad = v.copy(), np.zeros_like(v)
        else:
            self.observer.step(u)
            self.observer.start(u, starts)
            self._prev_vd[starts], self._ad[starts] = v[starts], 0.0
        e, de = self.observer.offset()
        vd = v + de
        beta = h.agent_dt / (h.agent_dt + g.acceleration_filter)
        self._ad = self._ad + beta * ((vd - self._prev_vd) / h.agent_dt - self._ad)
        self._prev_vd = vd
        u_assist = (
            g.feedforward * (h.robot_mass * self._ad + h.robot_damping * vd)
            + g.stiffness * e
            + g.damping * de
        )
        return u_assist / h.max_assist_force


@dataclass
class ProbeSettings:
    """The identification phase of :class:`ProbingController` (the env's excitation).

    A ``kind`` excitation (``"multisine"`` or ``"noise"``) of ``rms`` N per axis in ``band``
    (Hz) with ``lines`` lines per axis of a ``spectrum`` shape, on from the episode start for
    ``duration`` s, then off (:meth:`excitation` is the env's ``excitation`` spec; the env
    validates it).
    """

    rms: float = 1.0  # N per axis
    duration: float = 6.0  # s, probing phase from t = 0
    band: tuple[float, float] = (2.0, 15.0)  # Hz
    lines: int = 12
    kind: str = "multisine"
    spectrum: str = "flat"  # line amplitudes: "flat" or "falling" (∝ 1 / f, more at low f)

    def __post_init__(self) -> None:
        d = self.duration
        if (
            isinstance(d, bool)
            or not isinstance(d, int | float)
            or not (math.isfinite(d) and d > 0)
        ):
            raise ValueError(f"probe duration must be a finite number of seconds > 0, got {d!r}")

    def excitation(self) -> dict[str, Any]:
        """The AdmittanceHandle ``excitation`` spec of this phase."""
        return {
            "kind": self.kind,
            "rms": self.rms,
            "band": tuple(self.band),
            "lines": self.lines,
            "start": 0.0,
            "stop": float(self.duration),
            "spectrum": self.spectrum,
        }


class ProbingController(ImpedanceObserverController):
    """Probe, identify the hand, assist with the identified impedance.

    The env (an AdmittanceHandle with ``set_excitation``) excites the handle during the
    :class:`ProbeSettings` phase; the HumanIntention wrapper (``impedance="identify"``)
    identifies the hand from the response; the :class:`ImpedanceObserverController` law uses
    the estimator's default priors until the identification is valid and the identified
    impedance from then on. Build it with ``agents.policies.build_policy("probing", env)``,
    which switches the excitation on and wraps the env. ``probe`` records the phase.
    """

    def __init__(
        self,
        handle: HandleModel | None = None,
        gains: ObserverGains | None = None,
        layout: FeatureLayout | None = None,
        source: Any = None,
        probe: ProbeSettings | None = None,
    ) -> None:
        if source is None:
            raise ValueError(
                "ProbingController needs source= the HumanIntention(impedance='identify') "
                "estimator; build it with agents.policies.build_policy('probing', env)"
            )
        super().__init__(handle, gains, layout, source=source)
        self.probe = probe or ProbeSettings()

    @classmethod
    def from_env(
        cls, env: Any, gains: ObserverGains | None = None, probe: ProbeSettings | None = None
    ) -> ProbingController:
        """A controller on ``env`` (already excited and wrapped, see the class docstring)."""
        try:
            est = env.get_wrapper_attr("estimator")
        except AttributeError:
            est = None
        return cls(HandleModel.from_env(env), gains, observation_layout(env), est, probe)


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


def _probe_default(key: str) -> Any:
    """A default factory reading ``SurfaceForceEnv.default_config()[key]``."""
    return lambda: float(SurfaceForceEnv.default_config()[key])


@dataclass
class ProbeModel:
    """Task and probe parameters the force controller needs (SI units).

    Defaults are ``SurfaceForceEnv.default_config()``'s; :meth:`from_env` reads a live env.
    """

    force_setpoint: float = field(default_factory=_probe_default("force_setpoint"))  # N
    speed_setpoint: float = field(default_factory=_probe_default("speed_setpoint"))  # m/s, +t
    p_gain: float = field(default_factory=_probe_default("p_gain"))  # N/m, PD stiffness
    target_speed: float = field(default_factory=_probe_default("target_speed"))  # m/s per action
    agent_dt: float = field(default_factory=_probe_default("agent_dt"))  # s
    #: N/m, the perception's virtual soft finger K_v
    finger_stiffness: float = field(default_factory=_probe_default("finger_stiffness"))

    @classmethod
    def from_env(cls, env: Any) -> ProbeModel:
        """Read the parameters from ``env`` (:func:`env_constants`); missing keys raise."""
        cfg = env_constants(env)
        missing = [k for k in cls.__dataclass_fields__ if k not in cfg]
        if missing:
            raise ValueError(
                f"the env configuration lacks {missing}: the surface_force controller needs "
                "the SurfaceForce task parameters"
            )
        return cls(**{k: float(cfg[k]) for k in cls.__dataclass_fields__})


class SurfaceForceController(Controller):
    """Normal-force regulation while sliding, on the SurfacePerception observation.

    Reads the blocks ``velocity``, ``force``, ``surface_normal``, ``surface_stiffness`` and
    ``estimate_valid`` of the observation layout.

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

    NEEDS: dict[str, int] = {  # noqa: RUF012  (class constant)
        "velocity": 2,
        "force": 2,
        "surface_normal": 2,
        "surface_stiffness": 1,
        "estimate_valid": 1,
    }
    _hint = "the SurfacePerception-wrapped SurfaceForce observation"

    def __init__(
        self,
        probe: ProbeModel | None = None,
        gains: SurfaceForceGains | None = None,
        layout: FeatureLayout | None = None,
    ) -> None:
        self.probe = probe or ProbeModel()
        self.gains = gains or SurfaceForceGains()
        self.layout = PERCEPTION_LAYOUT if layout is None else layout
        self._slices = _resolve_layout(self.layout, self.NEEDS, "surface_force", self._hint)
        self._normal: np.ndarray | None = None
        self._contact: np.ndarray | None = None
        self._have_estimate: np.ndarray | None = None
        self._k_eff: np.ndarray | None = None

    @classmethod
    def from_env(cls, env: Any, gains: SurfaceForceGains | None = None) -> SurfaceForceController:
        """A controller with the env's task parameters and observation layout."""
        return cls(ProbeModel.from_env(env), gains, observation_layout(env))

    def plant_gain(self, stiffness: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Target-to-normal-force gain ``K_eff`` (N/m) from the estimated series stiffness."""
        pr, g = self.probe, self.gains
        kv = pr.finger_stiffness
        soft = valid & (stiffness > 0) & (stiffness < g.rigid_ratio * kv)
        k_s = np.where(soft, stiffness * kv / np.maximum(kv - stiffness, 1e-9), np.inf)
        return np.where(soft, pr.p_gain * k_s / (pr.p_gain + np.where(soft, k_s, 1.0)), pr.p_gain)

    def _act(self, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        pr, g, sl = self.probe, self.gains, self._slices
        n = len(obs)
        force, vel = obs[:, sl["force"]], obs[:, sl["velocity"]]
        valid = obs[:, sl["estimate_valid"]][:, 0] > 0.5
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
        est = obs[:, sl["surface_normal"]]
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
        stiffness = obs[:, sl["surface_stiffness"]][:, 0]
        self._k_eff[valid] = self.plant_gain(stiffness[valid], valid[valid])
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
