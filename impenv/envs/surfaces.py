"""Surface materials for the SlidingProbe envs: stiffness, damping and Coulomb friction.

A :class:`Surface` describes the material the probe slides on. ``stiffness=None`` (or ``inf``)
means a rigid surface; the env then simulates it with a very stiff penalty contact (see
``SlidingProbeEnv.default_config()["rigid_contact_stiffness"]``). Presets follow the
impedance-perception paper (section IV): acrylic board, metal file, sponge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
        mu = float(self.friction)
        if not math.isfinite(mu) or mu < 0.0:
            raise ValueError(f"friction must be finite and >= 0, got {self.friction!r}")
        if self.stiffness is not None:
            k = float(self.stiffness)
            if math.isnan(k) or k <= 0.0:
                raise ValueError(
                    f"stiffness must be > 0 (N/m), or None/inf for rigid, got {self.stiffness!r}"
                )
        d = float(self.damping)
        if not math.isfinite(d) or d < 0.0:
            raise ValueError(f"damping must be finite and >= 0 (Ns/m), got {self.damping!r}")

    @property
    def rigid(self) -> bool:
        """True for a rigid surface (stiffness None or inf)."""
        return self.stiffness is None or math.isinf(float(self.stiffness))

    @property
    def nominal_stiffness(self) -> float:
        """Material stiffness in N/m (``inf`` for rigid surfaces)."""
        return math.inf if self.rigid else float(self.stiffness)  # type: ignore[arg-type]


def series_stiffness(k_a: float, k_b: float) -> float:
    """Stiffness (N/m) of two springs ``k_a``, ``k_b`` (N/m, > 0, ``inf`` = rigid) in series.

    ``k_a k_b / (k_a + k_b)``; a rigid spring (``inf``) in series with another gives the other.
    ``SlidingProbeEnv`` reports ``info["stiffness"]`` as the simulated contact stiffness in
    series with the virtual soft finger.
    """
    a, b = float(k_a), float(k_b)
    for name, k in (("k_a", a), ("k_b", b)):
        if math.isnan(k) or k <= 0.0:
            raise ValueError(f"{name} must be > 0 (N/m) or inf, got {k!r}")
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
