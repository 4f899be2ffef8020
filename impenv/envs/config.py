"""Configuration helpers shared by the environments: key validation and boundary checks.

Every env keeps a ``default_config()`` dict (units in comments). User overrides are merged with
:func:`merge_config`, which rejects unknown keys instead of swallowing typos.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np


def merge_config(defaults: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict:
    """Return ``defaults`` updated by ``overrides``; unknown keys raise ``ValueError``."""
    cfg = dict(defaults)
    if overrides is None:
        return cfg
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; allowed keys are {sorted(defaults)}")
    cfg.update(overrides)
    return cfg


def require_positive(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless every element of ``value`` is finite and > 0."""
    arr = np.asarray(value, dtype=float)
    if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def require_nonnegative(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless every element of ``value`` is finite and >= 0."""
    arr = np.asarray(value, dtype=float)
    if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


def require_choice(name: str, value: Any, allowed: Iterable[Any]) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``allowed``."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def require_range(name: str, value: Any, low: float, high: float) -> None:
    """Raise ``ValueError`` unless ``low < value < high`` elementwise (open interval)."""
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr <= low) or np.any(arr >= high):
        raise ValueError(f"{name} must lie in the open interval ({low}, {high}), got {value!r}")


def check_action(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Validate an agent action: finite, of ``shape``; return it clipped to [-1, 1] as float64.

    NaN or inf raise ``ValueError``; finite values outside [-1, 1] are clipped (documented
    behaviour of every impenv env).
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a!r}")
    return np.clip(a, -1.0, 1.0)
