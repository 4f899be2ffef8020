"""Surface materials for the SlidingProbe envs: stiffness, damping and Coulomb friction.

A :class:`Surface` describes the material the probe slides on. ``stiffness=None`` (or ``inf``)
means a rigid surface; the env then simulates it with a very stiff penalty contact (see
``SlidingProbeEnv.default_config()["rigid_contact_stiffness"]``). Presets follow the
impedance-perception paper (section IV): acrylic board, metal file, sponge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from impenv._checks import as_real, check_nonnegative, check_range

PRESET_NAMES = ("acrylic", "file", "sponge")


@dataclass(frozen=True)
class Surface:
    """A flat surface material.

    Attributes:
        friction: Coulomb friction coefficient μ between probe and surface (dimensionless, >= 0).
        stiffness: normal stiffness (N/m, > 0); ``None`` or ``inf`` for a rigid surface.
        damping: normal damping (Ns/m, >= 0) of a compliant surface; ignored for rigid ones
            (the env's rigid penalty contact has its own damping).
        name: label used for rendering and ``info``.
    """

    friction: float
    stiffness: float | None = None
    damping: float = 0.0
    name: str = "custom"

    def __post_init__(self) -> None:
        check_nonnegative("friction", self.friction)
        if self.stiffness is not None:
            _check_stiffness("stiffness", self.stiffness, "None or inf for rigid")
        check_nonnegative("damping", self.damping, unit="Ns/m")

    @property
    def rigid(self) -> bool:
        """True for a rigid surface (stiffness None or inf)."""
        return self.stiffness is None or math.isinf(float(self.stiffness))

    @property
    def nominal_stiffness(self) -> float:
        """Material stiffness in N/m (``inf`` for rigid surfaces)."""
        return math.inf if self.rigid else float(self.stiffness)  # type: ignore[arg-type]


def _check_stiffness(name: str, value: Any, rigid: str) -> float:
    """A stiffness (N/m): finite and > 0, or ``inf`` (rigid, spelled ``rigid`` in the message)."""
    k = as_real(name, value, f"> 0 N/m, or {rigid}")
    if k == math.inf:
        return k
    return check_range(name, k, 0.0, unit="N/m", low_open=True, note=f"or {rigid}")


def series_stiffness(k_a: float, k_b: float) -> float:
    """Stiffness (N/m) of two springs ``k_a``, ``k_b`` (N/m, > 0, ``inf`` = rigid) in series.

    ``k_a k_b / (k_a + k_b)``; a rigid spring (``inf``) in series with another gives the other.
    ``SlidingProbeEnv`` reports ``info["stiffness"]`` as the simulated contact stiffness in
    series with the virtual soft finger.
    """
    a = _check_stiffness("k_a", k_a, "inf for rigid")
    b = _check_stiffness("k_b", k_b, "inf for rigid")
    if math.isinf(a):
        return b
    if math.isinf(b):
        return a
    return a * b / (a + b)


PRESETS: dict[str, Surface] = {
    "acrylic": Surface(friction=0.15, stiffness=None, name="acrylic"),
    "file": Surface(friction=0.45, stiffness=None, name="file"),
    "sponge": Surface(friction=0.41, stiffness=260.0, damping=1.0, name="sponge"),
}


def get_surface(surface: str | Surface) -> Surface:
    """Return a preset by name or a validated custom :class:`Surface`.

    Raises ``ValueError`` naming ``surface`` and the allowed values otherwise.
    """
    if isinstance(surface, Surface):
        return surface
    if isinstance(surface, str) and surface in PRESETS:
        return PRESETS[surface]
    raise ValueError(
        f"surface must be one of {PRESET_NAMES} or a Surface instance, got {surface!r}"
    )
