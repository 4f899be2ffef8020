"""Simulated humans that grasp the AdmittanceHandle: a hand-impedance model and a two-link arm.

Both humans track a latent desired trajectory ``x_d(t)`` (a
:class:`~impenv.envs.paths.PeriodicPath`) and own pymunk bodies added to the env's space.
The env couples the human's hand point to the handle by a stiff grasp spring-damper and
*reads* the interaction force from that coupling (F/T-sensor-like); no human computes
``u_int`` itself.

The :class:`Human` abstract base class is the protocol between the env and a human model; the
env holds one and never branches on its name. A human declares the config keys it reads
(:meth:`Human.default_config`, merged into the env's config), validates them and its
per-episode parameters, builds its pymunk bodies, and is stepped by the env at the physics rate:
``prepare`` (once per agent step) → for every substep ``actuate(k, hand, fcx, fcy)`` → pymunk step
→ ``hand = hand_state()``. The hand state returned by :meth:`Human.hand_state` is passed back
into :meth:`Human.actuate`, nothing is cached between the two. Ground truth:
:meth:`Human.impedance_matrices`. A new human is one subclass plus one line in :data:`HUMANS`.

Sign conventions (shared with the env): positions in the handle's workspace frame (m, origin at
the workspace centre); ``e = x_d - x``; forces in N; joint angles counter-clockwise (rad).

Per-episode parameters are drawn from the env's ``np_random`` in :meth:`sample_params`
(domain randomisation: every nominal impedance value is scaled by ``U(1 - r, 1 + r)`` with
``r = human_param_range``); ``reset(options={"human_params": {...}})`` fixes any of them.

Noise models (documented once, used by both humans):

- *Signal-dependent neural noise*: the muscle force (impedance human) or joint torque (arm) is
  multiplied by ``1 + noise * z(t)`` where ``z`` is a unit-variance first-order low-pass
  (time constant ``neural_noise_tau``) Gaussian process, per axis / joint.
- *Feedforward specification error*: the feedforward term is scaled by ``1 + ff_error`` per
  axis / joint, ``ff_error ~ N(0, feedforward_error²)`` drawn once per episode (a wrong
  internal model of the own limb and of the handle).
"""

from __future__ import annotations

import abc
import math
from typing import Any, ClassVar

import numpy as np
import pymunk

from impenv.envs.config import (
    Param,
    Real,
    defaults,
    require_nonnegative,
    require_positive,
    validate,
)

# Table I of Medina et al.: average hand damping (Ns/m) and stiffness (N/m), (x, y).
TABLE_I = {
    "high": {"damping": (48.07, 60.29), "stiffness": (576.8, 723.5)},
    "low": {"damping": (9.89, 12.4), "stiffness": (118.7, 148.4)},
}
PRESETS = ("low", "high")

#: Hand mass of the impedance human (kg, per axis); Table I gives no mass, 1.5 kg is of the
#: order of the two-link arm's endpoint mass in its workspace.
IMPEDANCE_HAND_MASS = (1.5, 1.5)

# Two-link arm (Franklin/Burdet-type neuromechanical model).
ARM_LENGTHS = (0.31, 0.34)  # m, upper arm, forearm + hand
ARM_MASSES = (1.93, 1.52)  # kg
ARM_INERTIAS = (0.04, 0.06)  # kg m², about the segment's centre of mass
ARM_COM = (0.165, 0.19)  # m, centre of mass from the proximal joint
#: Muscle moment arms (m), rows: shoulder flexor/extensor, elbow flexor/extensor, bi-articular
#: flexor/extensor; columns: shoulder, elbow. Franklin et al. (J Neurosci 2008) / Tee et al.
#: (Biol Cybern 2010). With K_0 = 3360 N/m this yields hand stiffness of the order of Table I;
#: the larger moment arms of Franklin et al. 2009 (up to 5.4 cm) would put the hand stiffness
#: above Table I even without co-contraction.
MOMENT_ARMS = 0.01 * np.array(
    [[2.0, 0.0], [-2.0, 0.0], [0.0, 2.0], [0.0, -2.0], [1.5, 2.0], [-2.0, -1.5]]
)
ARM_K0 = {"low": 3360.0, "high": 16800.0}  # N/m, constant muscle stiffness
ARM_K1_RATIO = 0.035  # K_1 = 0.035 K_0
ARM_DAMPING_RATIO = 1.0 / 12.0  # D_λ = K_λ / 12 (s)
#: Co-contraction level u_CNS (same for all six muscles) for which the mean measured hand
#: stiffness along the paper path matches Table I (see benchmarks/human_impedance.py).
ARM_U_CNS = 50.0
#: Shoulder position (m) in the workspace frame: 0.22 m right of and 0.37 m below the
#: workspace centre (a right arm reaching forward-left, elbow out), chosen by a grid search
#: over shoulder positions for Table I's ratio k_y / k_x (benchmarks/human_impedance.py
#: measures it).
ARM_SHOULDER = (0.22, -0.37)


# Property setters called directly: skips pymunk's per-instance __setattr__ hook in the hot loop.
_SET_FORCE = pymunk.Body.force.fset
_SET_TORQUE = pymunk.Body.torque.fset


def _scaled(rng: np.random.Generator, nominal: np.ndarray, r: float) -> np.ndarray:
    return nominal * rng.uniform(1.0 - r, 1.0 + r, size=nominal.shape)


def _check_keys(given: dict[str, Any], allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown human_params key(s) {unknown}; allowed keys are {list(allowed)}")


MAX_FF_ERROR = 1.0  # bound of |ff_error| (relative feedforward scale error)
MAX_NOISE = 1.0  # bound of the signal-dependent noise coefficient (relative std)


def _check_common_params(p: dict[str, Any]) -> None:
    """Validate the parameters both humans share: ``ff_error`` (2,) in [-1, 1], ``noise`` in
    [0, 1]."""
    ff = np.asarray(p["ff_error"], dtype=float)
    if not np.all(np.isfinite(ff)) or np.any(np.abs(ff) > MAX_FF_ERROR):
        raise ValueError(
            f"human_params['ff_error'] must lie in [-{MAX_FF_ERROR}, {MAX_FF_ERROR}], got {ff}"
        )
    require_nonnegative("human_params['noise']", p["noise"])
    if p["noise"] > MAX_NOISE:
        raise ValueError(f"human_params['noise'] must lie in [0, {MAX_NOISE}], got {p['noise']}")


class Human(abc.ABC):
    """A simulated human grasping the handle (the env-human protocol, see the module docstring).

    Constructed with the preset name and the env's merged config; :meth:`sample_params` draws
    and validates one episode's parameters; :meth:`build` adds its bodies to the episode's
    pymunk space (``handle`` is the handle body, for humans that need it).
    """

    #: registry name (the env's ``human=`` argument)
    kind: ClassVar[str]
    #: keys accepted in ``reset(options={"human_params": {...}})``
    param_keys: ClassVar[tuple[str, ...]]
    #: the env-config keys this human reads (merged into the env's config)
    config_table: ClassVar[dict[str, Param]] = {}

    def __init__(self, preset: str, cfg: dict[str, Any]) -> None:
        self.preset = preset
        self.cfg = cfg

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """The env-config keys this human reads, with their defaults (see :attr:`config_table`)."""
        return defaults(cls.config_table)

    @classmethod
    def validate_config(cls, cfg: dict[str, Any]) -> None:
        """Raise ``ValueError`` naming the key if one of this human's config values is invalid."""
        validate(cls.config_table, cfg)

    def check_path(self, path: Any) -> None:  # noqa: B027 (optional hook)
        """Raise ``ValueError`` if the human cannot follow ``path`` (a PeriodicPath)."""

    @abc.abstractmethod
    def sample_params(self, rng: np.random.Generator, overrides: dict[str, Any]) -> dict:
        """This episode's parameters drawn from ``rng``; ``overrides`` fix any of
        :attr:`param_keys`; invalid values raise ``ValueError``."""

    def hand_bounds(self, params: dict | None) -> tuple[float, float, float] | None:
        """Conservative scalars (smallest hand mass kg, largest hand damping Ns/m, largest hand
        stiffness N/m, over axes and postures) for the env's stability check, for ``params``
        or (``None``) the worst case over the configured draw range; ``None`` when nothing is
        grasped."""
        return None

    @abc.abstractmethod
    def build(
        self,
        space: pymunk.Space,
        params: dict,
        x0: np.ndarray,
        v0: np.ndarray,
        dt: float,
        handle: pymunk.Body | None = None,
    ) -> None:
        """Add the bodies at the initial hand position (m) and velocity (m/s)."""

    def prepare(self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray, w: np.ndarray) -> None:  # noqa: B027
        """Desired state at this step's substep times ((n, 2) each) and noise draws (n, 2)."""

    @abc.abstractmethod
    def hand_state(self) -> tuple[float, ...]:
        """Hand state; its first four entries are x, y (m), vx, vy (m/s)."""

    def actuate(self, k: int, hand: tuple[float, ...], fcx: float, fcy: float) -> None:  # noqa: B027
        """Set the forces for substep ``k`` given the hand state ``hand`` (from
        :meth:`hand_state`) and the grasp force (fcx, fcy) N on the handle, whose reaction acts
        on the hand."""

    @abc.abstractmethod
    def impedance_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current Cartesian hand mass (kg), damping (Ns/m), stiffness (N/m), each (2, 2)."""

    def impedance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonals (2,) of :meth:`impedance_matrices`."""
        return tuple(x.diagonal().copy() for x in self.impedance_matrices())  # type: ignore[return-value]

    def view_points(self, path: Any) -> np.ndarray:
        """(n, 2) points (m) the rendering must show besides the workspace."""
        return np.empty((0, 2))

    def draw(self, canvas: Any, handle: np.ndarray) -> None:  # noqa: B027
        """Draw the human on the env's canvas."""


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


def coupled_rates(m: float, dr: float, kg: float, dg: float, hand: tuple | None) -> tuple:
    """Largest damping rate (1/s) and angular frequency (rad/s) of the handle (mass ``m``,
    damping ``dr``) grasped by a spring-damper (``kg``, ``dg``) to a hand (mass, damping,
    stiffness) anchored by its own impedance: eigenvalues of M^-1/2 C M^-1/2 and M^-1/2 K M^-1/2."""
    if hand is None:
        return dr / m, 0.0
    mh, dh, kh = hand
    s = np.array([1.0 / math.sqrt(m), 1.0 / math.sqrt(mh)])
    c = np.array([[dr + dg, -dg], [-dg, dh + dg]]) * np.outer(s, s)
    k = np.array([[kg, -kg], [-kg, kg + kh]]) * np.outer(s, s)
    return float(np.linalg.eigvalsh(c)[-1]), math.sqrt(max(float(np.linalg.eigvalsh(k)[-1]), 0.0))


class _NoiseFilter:
    """Unit-variance first-order low-pass Gaussian noise, advanced one physics step at a time."""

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
        _check_keys(overrides, self.param_keys)
        r = self.cfg["human_param_range"]
        p = {key: _scaled(rng, val, r) for key, val in self.nominal.items()}
        p["ff_error"] = rng.normal(0.0, self.cfg["feedforward_error"], size=2)
        p["noise"] = float(self.cfg["neural_noise"])
        for key, val in overrides.items():
            p[key] = (
                float(val)
                if key == "noise"
                else np.broadcast_to(np.asarray(val, dtype=float), (2,)).copy()
            )
        for key in ("mass", "damping", "stiffness"):
            require_positive(f"human_params[{key!r}]", p[key])
        if np.any(p["mass"] > self.MAX_MASS):
            raise ValueError(
                f"human_params['mass'] must lie in (0, {self.MAX_MASS}] kg, got {p['mass']}"
            )
        _check_common_params(p)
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
        self._noise = _NoiseFilter(dt, self.cfg["neural_noise_tau"], 2)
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
        _SET_FORCE(self.body, (fx - fcx, (fy - fcy) * self._my_scale))

    def draw(self, canvas: Any, handle: np.ndarray) -> None:
        canvas.circle(self.body.position, 0.006, (230, 150, 60))


class TwoLinkArmHuman(Human):
    """Planar shoulder-elbow arm of pymunk bodies and pivot joints, six muscles.

    Muscle stiffness ``K_λ = K_0 + K_1 u_CNS`` (N/m) and damping ``D_λ = K_λ / 12`` (Ns/m) act on
    the muscle-length errors ``A (q_d - q)`` (A: :data:`MOMENT_ARMS`), i.e. joint stiffness
    ``K_q = Aᵀ diag(K_λ) A`` (Nm/rad) and damping ``D_q = K_q / 12``. Joint torque
    ``τ = (1 + ff_error) τ_FF + K_q (q_d - q) + D_q (q̇_d - q̇)`` times the signal-dependent noise,
    with ``τ_FF`` the arm's inverse dynamics along ``q_d`` (inverse kinematics of x_d, elbow out)
    plus ``handle_model · Jᵀ (M_r ẍ_d + D_r ẋ_d)``, the human's learned internal model of the
    handle (paper eq. 3, τ̂_int). ``handle_model`` = 0 (default) is a human who has not learned
    the handle: like the impedance human, the handle's dynamics then show up as tracking error
    that the arm's impedance corrects, which is what the intention estimators must infer;
    1 is a fully adapted human who tracks x_d almost perfectly with feedforward alone.
    Parameters: ``u_cns`` (co-contraction, same for all muscles), ``ff_error`` (2,) per joint,
    ``noise`` (scalar).
    """

    kind = "two_link"
    param_keys = ("u_cns", "ff_error", "noise")
    config_table: ClassVar[dict[str, Param]] = {
        **SHARED_CONFIG,
        "u_cns": Param(ARM_U_CNS, Real(0.0, 1e5), "co-contraction of the six muscles"),
        "handle_model": Param(
            0.0, Real(0.0, 1.0), "share of the handle's dynamics in the arm's feedforward"
        ),
        "shoulder": Param(
            ARM_SHOULDER, Real(-10.0, 10.0, shapes=((2,),)), "m, shoulder in the workspace frame"
        ),
    }

    def __init__(self, preset: str, cfg: dict[str, Any]) -> None:
        super().__init__(preset, cfg)
        self.k0 = ARM_K0[preset]
        self.shoulder = np.asarray(cfg["shoulder"], dtype=float)
        self.robot_mass = np.asarray(cfg["robot_mass"], dtype=float)
        self.robot_damping = np.asarray(cfg["robot_damping"], dtype=float)
        self.handle_model = float(cfg["handle_model"])

    def sample_params(self, rng: np.random.Generator, overrides: dict[str, Any]) -> dict:
        """Draw this episode's parameters; ``overrides`` fix any of :attr:`param_keys`."""
        _check_keys(overrides, self.param_keys)
        r = self.cfg["human_param_range"]
        p: dict[str, Any] = {
            "u_cns": float(_scaled(rng, np.array([self.cfg["u_cns"]]), r)[0]),
            "ff_error": rng.normal(0.0, self.cfg["feedforward_error"], size=2),
            "noise": float(self.cfg["neural_noise"]),
        }
        for key, val in overrides.items():
            p[key] = (
                np.broadcast_to(np.asarray(val, dtype=float), (2,)).copy()
                if key == "ff_error"
                else float(val)
            )
        require_nonnegative("human_params['u_cns']", p["u_cns"])
        _check_common_params(p)
        return p

    def check_path(self, path: Any) -> None:
        """Reach check, and the postures along the path for :meth:`hand_bounds`."""
        l1, l2 = ARM_LENGTHS
        outline = path.outline(2000)
        dist = np.linalg.norm(outline - self.shoulder, axis=1)
        if dist.max() >= 0.98 * (l1 + l2) or dist.min() <= 1.2 * abs(l1 - l2):
            raise ValueError(
                f"shoulder {self.cfg['shoulder']!r}: the two-link arm cannot reach the whole "
                f"path comfortably (hand distance {dist.min():.3f}..{dist.max():.3f} m, "
                f"allowed ({1.2 * abs(l1 - l2):.3f}, {0.98 * (l1 + l2):.3f}) m)"
            )
        q1, q2 = self.inverse_kinematics(outline[::10])
        jinv = np.linalg.inv(self.jacobian(q1, q2))
        mx = np.einsum("nji,njk,nkl->nil", jinv, self.mass_matrix(q2), jinv)
        kx = np.einsum("nji,jk,nkl->nil", jinv, MOMENT_ARMS.T @ MOMENT_ARMS, jinv)
        # smallest endpoint mass and largest endpoint stiffness per unit muscle stiffness
        self._posture_bounds = (
            float(np.linalg.eigvalsh(mx)[:, 0].min()),
            float(np.linalg.eigvalsh(kx)[:, -1].max()),
        )

    def hand_bounds(self, params: dict | None) -> tuple[float, float, float]:
        m_min, k_unit = self._posture_bounds
        if params is None:
            u_cns = self.cfg["u_cns"] * (1.0 + self.cfg["human_param_range"])
        else:
            u_cns = params["u_cns"]
        k = self.k0 * (1.0 + ARM_K1_RATIO * u_cns) * k_unit
        return m_min, ARM_DAMPING_RATIO * k, k

    # --- kinematics (vectorised over leading axes) -------------------------------------------
    def inverse_kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) q1 (shoulder, absolute) and q2 (elbow, relative) reaching ``x``."""
        l1, l2 = ARM_LENGTHS
        p = np.asarray(x) - self.shoulder
        c2 = (np.sum(p * p, axis=-1) - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        q2 = np.arccos(np.clip(c2, -1.0, 1.0))
        q1 = np.arctan2(p[..., 1], p[..., 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        return q1, q2

    @staticmethod
    def jacobian(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
        """Hand Jacobian d x / d q, shape (..., 2, 2) (m/rad)."""
        l1, l2 = ARM_LENGTHS
        s1, c1 = np.sin(q1), np.cos(q1)
        s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
        j = np.empty((*np.shape(q1), 2, 2))
        j[..., 0, 0] = -l1 * s1 - l2 * s12
        j[..., 0, 1] = -l2 * s12
        j[..., 1, 0] = l1 * c1 + l2 * c12
        j[..., 1, 1] = l2 * c12
        return j

    @staticmethod
    def mass_matrix(q2: np.ndarray) -> np.ndarray:
        """Joint-space inertia (..., 2, 2) (kg m²) of the horizontal two-link arm."""
        (l1, _), (m1, m2), (i1, i2), (r1, r2) = ARM_LENGTHS, ARM_MASSES, ARM_INERTIAS, ARM_COM
        c2 = np.cos(q2)
        mm = np.empty((*np.shape(q2), 2, 2))
        mm[..., 0, 0] = i1 + i2 + m1 * r1**2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c2)
        mm[..., 0, 1] = mm[..., 1, 0] = i2 + m2 * (r2**2 + l1 * r2 * c2)
        mm[..., 1, 1] = i2 + m2 * r2**2
        return mm

    def feedforward(
        self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired joint angles, velocities (n, 2) and feedforward torques (n, 2) (Nm)."""
        l1, l2 = ARM_LENGTHS
        q1, q2 = self.inverse_kinematics(xd)
        j = self.jacobian(q1, q2)
        det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
        jinv = (
            np.stack(
                [np.stack([j[:, 1, 1], -j[:, 0, 1]], -1), np.stack([-j[:, 1, 0], j[:, 0, 0]], -1)],
                1,
            )
            / det[:, None, None]
        )
        dq = np.einsum("nij,nj->ni", jinv, vd)
        w1, w12 = dq[:, 0], dq[:, 0] + dq[:, 1]
        jdq = np.stack(
            [
                -l1 * np.cos(q1) * w1**2 - l2 * np.cos(q1 + q2) * w12**2,
                -l1 * np.sin(q1) * w1**2 - l2 * np.sin(q1 + q2) * w12**2,
            ],
            -1,
        )
        ddq = np.einsum("nij,nj->ni", jinv, ad - jdq)
        h = ARM_MASSES[1] * l1 * ARM_COM[1] * np.sin(q2)
        cor = np.stack([-h * (2 * dq[:, 0] * dq[:, 1] + dq[:, 1] ** 2), h * dq[:, 0] ** 2], -1)
        tau = np.einsum("nij,nj->ni", self.mass_matrix(q2), ddq) + cor
        if self.handle_model:
            f_handle = self.handle_model * (self.robot_mass * ad + self.robot_damping * vd)
            tau += np.einsum("nji,nj->ni", j, f_handle)
        return np.stack([q1, q2], -1), dq, tau * self._ff_scale

    # --- simulation ----------------------------------------------------------------------
    def build(
        self,
        space: pymunk.Space,
        params: dict,
        x0: np.ndarray,
        v0: np.ndarray,
        dt: float,
        handle: pymunk.Body | None = None,
    ) -> None:
        """Add the arm in the posture reaching ``x0`` with hand velocity ``v0``."""
        self.params = params
        self._ff_scale = 1.0 + params["ff_error"]
        k_muscle = self.k0 * (1.0 + ARM_K1_RATIO * params["u_cns"])
        self.kq = k_muscle * MOMENT_ARMS.T @ MOMENT_ARMS
        self.dq_gain = ARM_DAMPING_RATIO * self.kq
        self._kq = tuple(self.kq.ravel().tolist())
        self._dqg = tuple(self.dq_gain.ravel().tolist())
        (l1, l2), (m1, m2), (i1, i2), (r1, r2) = ARM_LENGTHS, ARM_MASSES, ARM_INERTIAS, ARM_COM
        q1, q2 = (float(v) for v in self.inverse_kinematics(np.asarray(x0)))
        jac = self.jacobian(np.array(q1), np.array(q2))
        w1, w2 = np.linalg.solve(jac, np.asarray(v0, dtype=float)).tolist()
        sx, sy = self.shoulder.tolist()
        th2 = q1 + q2
        self.upper = pymunk.Body(m1, i1)
        self.upper.angle = q1
        self.upper.position = (sx + r1 * math.cos(q1), sy + r1 * math.sin(q1))
        self.upper.angular_velocity = w1
        self.upper.velocity = (-r1 * math.sin(q1) * w1, r1 * math.cos(q1) * w1)
        ex, ey = sx + l1 * math.cos(q1), sy + l1 * math.sin(q1)
        evx, evy = -l1 * math.sin(q1) * w1, l1 * math.cos(q1) * w1
        self.fore = pymunk.Body(m2, i2)
        self.fore.angle = th2
        self.fore.position = (ex + r2 * math.cos(th2), ey + r2 * math.sin(th2))
        self.fore.angular_velocity = w1 + w2
        self.fore.velocity = (
            evx - r2 * math.sin(th2) * (w1 + w2),
            evy + r2 * math.cos(th2) * (w1 + w2),
        )
        self._tip = l2 - r2
        shoulder = pymunk.PivotJoint(space.static_body, self.upper, (sx, sy))
        elbow = pymunk.PivotJoint(self.upper, self.fore, (ex, ey))
        space.add(self.upper, self.fore, shoulder, elbow)
        self._noise = _NoiseFilter(dt, self.cfg["neural_noise_tau"], 2)
        self._c = params["noise"]
        self.muscle = (0.0, 0.0)

    def prepare(self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray, w: np.ndarray) -> None:
        """Desired hand state at this step's substep times ((n, 2) each) and noise (n, 2)."""
        q, dq, tau = self.feedforward(xd, vd, ad)
        self._q = q.tolist()
        self._dq = dq.tolist()
        self._tau = tau.tolist()
        self._w = w.tolist()

    def hand_state(self) -> tuple[float, ...]:
        """Hand (forearm tip) position (m) and velocity (m/s) x, y, vx, vy, then the forearm's
        angle (rad), angular velocity (rad/s) and the tip offset from its centre (m)."""
        fore = self.fore
        px, py = fore.position
        vx, vy = fore.velocity
        th, w = fore.angle, fore.angular_velocity
        rx, ry = self._tip * math.cos(th), self._tip * math.sin(th)
        return px + rx, py + ry, vx - w * ry, vy + w * rx, th, w, rx, ry

    def joint_state(self) -> tuple[float, float, float, float]:
        """q1, q2 (rad), q̇1, q̇2 (rad/s)."""
        q1, w1 = self.upper.angle, self.upper.angular_velocity
        return q1, self.fore.angle - q1, w1, self.fore.angular_velocity - w1

    def actuate(self, k: int, hand: tuple[float, ...], fcx: float, fcy: float) -> None:
        """Set joint torques for substep ``k``; the grasp reaction (-fcx, -fcy) acts at the tip."""
        th, w, rx, ry = hand[4:]
        up = self.upper
        q1, w1 = up.angle, up.angular_velocity
        e1, e2 = self._q[k][0] - q1, self._q[k][1] - (th - q1)
        de1, de2 = self._dq[k][0] - w1, self._dq[k][1] - (w - w1)
        kq, dg, ff = self._kq, self._dqg, self._tau[k]
        t1 = ff[0] + kq[0] * e1 + kq[1] * e2 + dg[0] * de1 + dg[1] * de2
        t2 = ff[1] + kq[2] * e1 + kq[3] * e2 + dg[2] * de1 + dg[3] * de2
        t1, t2 = self._noise.corrupt(t1, t2, self._w[k], self._c)
        self.muscle = (t1, t2)
        _SET_TORQUE(up, t1 - t2)
        _SET_FORCE(self.fore, (-fcx, -fcy))
        _SET_TORQUE(self.fore, t2 - rx * fcy + ry * fcx)

    def impedance_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current Cartesian hand mass (kg), damping (Ns/m), stiffness (N/m), each (2, 2):
        ``J⁻ᵀ X J⁻¹`` for X = M_q, D_q, K_q at the current joint angles (symmetric)."""
        q1, q2, _, _ = self.joint_state()
        jinv = np.linalg.inv(self.jacobian(np.array(q1), np.array(q2)))
        return tuple(  # type: ignore[return-value]
            jinv.T @ x @ jinv for x in (self.mass_matrix(np.array(q2)), self.dq_gain, self.kq)
        )

    def view_points(self, path: Any) -> np.ndarray:
        """Shoulder and elbow positions along the path (m)."""
        q1, _ = self.inverse_kinematics(path.outline(200))
        elbow = self.shoulder + ARM_LENGTHS[0] * np.stack([np.cos(q1), np.sin(q1)], -1)
        return np.vstack([self.shoulder[None], elbow])

    def draw(self, canvas: Any, handle: np.ndarray) -> None:
        sx, sy = self.shoulder.tolist()
        q1 = self.upper.angle
        l1 = ARM_LENGTHS[0]
        elbow = (sx + l1 * math.cos(q1), sy + l1 * math.sin(q1))
        x, y = self.hand_state()[:2]
        canvas.line((sx, sy), elbow, (230, 150, 60), 6)
        canvas.line(elbow, (x, y), (230, 150, 60), 5)
        canvas.circle((sx, sy), 0.012, (120, 80, 40))
        canvas.circle(elbow, 0.009, (120, 80, 40))


class NoHuman(Human):
    """No grasp: the handle moves under the assist force only (for tests of the admittance)."""

    kind = "none"
    param_keys: tuple[str, ...] = ()

    def sample_params(self, rng: np.random.Generator, overrides: dict[str, Any]) -> dict:
        _check_keys(overrides, self.param_keys)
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


#: Registry of the humans the env accepts (``human=`` name → class).
HUMANS: dict[str, type[Human]] = {
    "impedance": ImpedanceHuman,
    "two_link": TwoLinkArmHuman,
    "none": NoHuman,
}
