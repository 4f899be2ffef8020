"""Boundary checks of the perception package: ValueError/TypeError naming the parameter and the
allowed range (pure Python/numpy; the envs have their own in ``impenv.envs.config``)."""

from __future__ import annotations

import math
import numbers

import numpy as np


def check_positive(name: str, value: float) -> float:
    """``value`` as a float; ValueError naming ``name`` unless finite and > 0."""
    v = as_float(name, value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def check_nonnegative(name: str, value: float) -> float:
    """``value`` as a float; ValueError naming ``name`` unless finite and >= 0."""
    v = as_float(name, value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


def check_int(name: str, value: int, low: int, high: int) -> int:
    """``value`` as an int; ValueError naming ``name`` unless an integer in [low, high]."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if not (isinstance(value, float | np.floating) and float(value).is_integer()):
            raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    v = int(value)
    if not low <= v <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return v


def as_float(name: str, value: float) -> float:
    """``value`` as a float; TypeError naming ``name`` unless a real number (not bool/str)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    return float(value)


def check_range(name: str, value: float, low: float, high: float, unit: str = "") -> float:
    """``value`` as a float; ValueError naming ``name`` unless finite and in [low, high]."""
    v = as_float(name, value)
    if not (math.isfinite(v) and low <= v <= high):
        u = f" {unit}" if unit else ""
        raise ValueError(f"{name} must be in [{low:g}, {high:g}]{u}, got {value!r}")
    return v


def as_vector(name: str, value: object, dim: int) -> np.ndarray:
    """``value`` as a float64 array of shape (dim,): TypeError unless real numbers (bool and
    strings are refused), ValueError for another shape."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (dim,):
        return value  # the common case, checked cheaply
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real array of shape ({dim},), got {value!r}") from None
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be a real array of shape ({dim},), got dtype {arr.dtype}")
    if arr.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},), got {arr.shape}")
    return arr.astype(np.float64, copy=False)
