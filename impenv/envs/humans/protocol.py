"""The env-human protocol: the :class:`Human` base class and the grasped handle's rates.

The env holds one :class:`Human` and never branches on its name. A human declares the config
keys it reads (:meth:`Human.default_config`, merged into the env's config), validates them and
its per-episode parameters, builds its pymunk bodies, and is stepped by the env at the physics
rate: ``prepare`` (once per agent step) → for every substep ``actuate(k, hand, fcx, fcy)`` →
pymunk step → ``hand = hand_state()``. The hand state returned by :meth:`Human.hand_state` is
passed back into :meth:`Human.actuate`, nothing is cached between the two. Ground truth:
:meth:`Human.impedance_matrices`. Physics validity: :meth:`Human.hand_bounds` feeds
:func:`coupled_rates`, which the env compares with its physics step.

Per-episode parameters are drawn from the env's ``np_random`` in :meth:`Human.sample_params`;
``reset(options={"human_params": {...}})`` fixes any of them.
"""

from __future__ import annotations

import abc
import math
from typing import Any, ClassVar

import numpy as np
import pymunk

from impenv.envs.config import Param, defaults, validate


def check_param_keys(given: dict[str, Any], allowed: tuple[str, ...]) -> None:
    """Raise ``ValueError`` listing the ``human_params`` keys of ``given`` not in ``allowed``."""
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown human_params key(s) {unknown}; allowed keys are {list(allowed)}")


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
        """Draw the human on the env's :class:`impenv.envs.rendering.Canvas` (under the
        handle at ``handle``, m)."""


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
