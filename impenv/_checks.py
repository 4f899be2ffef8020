"""Scalar boundary checks shared by the envs and the estimators (pure numpy, no simulator).

Each ``check_*`` returns the value in canonical form (float, int, float64 array) or raises
``ValueError`` whose message names the parameter, the allowed range (with its unit) and the
value given. A value that is not a number at all (a string, ``None``, a bool, an array of
strings or objects) raises :class:`InvalidParameterError`, which is a ``TypeError`` and also a
``ValueError`` (as in scikit-learn), so a caller that catches configuration errors as
``ValueError`` sees it too. NaN and ±inf never pass a range check.

Layering: this module imports only the standard library and numpy, so that
``impenv.envs`` and ``impenv.estimators`` can both use it without importing each other.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "InvalidParameterError",
    "as_real",
    "as_real_array",
    "check_array_range",
    "check_choice",
    "check_int",
    "check_interval",
    "check_nonnegative",
    "check_optional_range",
    "check_positive",
    "check_range",
]

_REAL_KINDS = "iuf"  # numpy dtype kinds accepted as real numbers (bool, str, object are not)


class InvalidParameterError(ValueError, TypeError):
    """A parameter that is not a real number (or array of them) where one is required."""


def as_real(name: str, value: Any, expected: str = "") -> float:
    """``value`` as a float; :class:`InvalidParameterError` naming ``name`` (and ``expected``,
    the allowed range) unless a real number: Python or numpy int/float, not bool or str."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        what = f" ({expected})" if expected else ""
        raise InvalidParameterError(f"{name} must be a real number{what}, got {value!r}")
    return float(value)


def as_real_array(name: str, value: Any, expected: str) -> np.ndarray:
    """``value`` as a numpy array of a real dtype (int, uint, float; not yet converted), else
    :class:`InvalidParameterError` naming ``name`` and the ``expected`` form (bools, strings,
    objects and ragged nesting are not real arrays)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"{name} must be a real array of {expected}, got {value!r}"
        ) from None
    if arr.dtype.kind not in _REAL_KINDS:
        raise InvalidParameterError(
            f"{name} must be a real array of {expected}, got dtype {arr.dtype}"
        )
    return arr


def _describe(
    low: float, high: float, low_open: bool, high_open: bool, unit: str, note: str
) -> str:
    u = f" {unit}" if unit else ""
    if math.isfinite(low) and math.isfinite(high):
        left, right = "(" if low_open else "[", ")" if high_open else "]"
        text = f"in {left}{low:g}, {high:g}{right}{u}"
    elif math.isfinite(low):
        text = f"finite and {'>' if low_open else '>='} {low:g}{u}"
    elif math.isfinite(high):
        text = f"finite and {'<' if high_open else '<='} {high:g}{u}"
    else:
        text = "finite"
    return f"{text} ({note})" if note else text


def _inside(
    v: float | np.ndarray, low: float, high: float, low_open: bool, high_open: bool
) -> bool:
    """Whether every entry of ``v`` is finite and inside the interval."""
    above = v > low if low_open else v >= low
    below = v < high if high_open else v <= high
    return bool(np.all(np.isfinite(v) & above & below))


def check_range(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    unit: str = "",
    low_open: bool = False,
    high_open: bool = False,
    note: str = "",
    none_ok: bool = False,
) -> float:
    """``value`` as a finite float in the interval from ``low`` to ``high`` (closed ends unless
    ``low_open`` / ``high_open``; an infinite end is no bound). The message names ``name``, the
    interval with ``unit`` and ``note`` (e.g. how a bound derives from other parameters), and
    starts "None or" when ``none_ok`` (as :func:`check_optional_range` uses it)."""
    text = _describe(low, high, low_open, high_open, unit, note)
    text = f"None or {text}" if none_ok else text
    v = as_real(name, value, text)
    if not _inside(v, low, high, low_open, high_open):
        raise ValueError(f"{name} must be {text}, got {value!r}")
    return v


def check_optional_range(
    name: str, value: Any, low: float = -math.inf, high: float = math.inf, **options: Any
) -> float | None:
    """``None``, or ``value`` checked as by :func:`check_range` with the same keyword
    ``options`` (``unit``, ``low_open``, ``high_open``, ``note``)."""
    if value is None:
        return None
    return check_range(name, value, low, high, none_ok=True, **options)


def check_positive(name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless finite and > 0."""
    return check_range(name, value, 0.0, unit=unit, low_open=True)


def check_nonnegative(name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless finite and >= 0."""
    return check_range(name, value, 0.0, unit=unit)


def check_array_range(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    shapes: Sequence[tuple[int, ...]],
    unit: str = "",
    low_open: bool = False,
    high_open: bool = False,
    note: str = "",
) -> np.ndarray:
    """``value`` as a float64 array of one of ``shapes`` (``()`` a scalar) whose every entry is
    in the interval of :func:`check_range` (same ends, same message); a bool, a string or an
    array of them raises :class:`InvalidParameterError`, another shape ``ValueError``."""
    text = _describe(low, high, low_open, high_open, unit, note)
    allowed = " or ".join(str(s) for s in shapes)
    arr = as_real_array(name, value, f"shape {allowed}, entries {text}")
    if arr.shape not in shapes:
        raise ValueError(f"{name} must have shape {allowed}, got {value!r}")
    arr = arr.astype(np.float64, copy=False)
    if not _inside(arr, low, high, low_open, high_open):
        raise ValueError(f"{name} must be {text}, got {value!r}")
    return arr


def check_int(
    name: str, value: Any, low: int, high: int | None = None, *, allow_float: bool = True
) -> int:
    """``value`` as an int in [low, high] (``high`` None: no upper bound); integral floats are
    accepted unless ``allow_float`` is False, bools and other non-numbers never are
    (:class:`InvalidParameterError`)."""
    span = f">= {low}" if high is None else f"in [{low}, {high}]"
    message = f"{name} must be an integer {span}, got {value!r}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidParameterError(message)
    if not isinstance(value, numbers.Integral) and (
        not allow_float or not float(value).is_integer()
    ):
        raise ValueError(message)
    v = int(value)
    if v < low or (high is not None and v > high):
        raise ValueError(message)
    return v


def check_choice(name: str, value: Any, allowed: Iterable[Any]) -> Any:
    """``value`` if it is one of ``allowed`` (a bool only if a bool is allowed), else
    ``ValueError`` naming ``name`` and the choices."""
    allowed = tuple(allowed)
    is_bool = isinstance(value, bool | np.bool_)
    if (is_bool and not any(isinstance(a, bool) for a in allowed)) or value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return value


def check_interval(
    name: str,
    value: Any,
    low: float,
    high: float,
    *,
    unit: str = "",
    note: str = "",
    low_closed: bool = False,
) -> tuple[float, float]:
    """A pair ``(a, b)`` of finite floats with ``low < a < b < high`` (``low <= a`` when
    ``low_closed``; an infinite end, ``±math.inf``, is no bound), e.g. a frequency band;
    ``ValueError`` naming ``name`` and the bounds."""
    left = f"{low:g} {'<=' if low_closed else '<'} " if math.isfinite(low) else ""
    right = f" < {high:g}" if math.isfinite(high) else ""
    u = f" {unit}" if unit else ""
    n = f" ({note})" if note else ""
    text = f"a pair (low, high) with {left}low < high{right}{u}{n}"
    if isinstance(value, str | bytes):
        raise InvalidParameterError(f"{name} must be {text}, got {value!r}")
    try:
        a, b = value
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be {text}, got {value!r}") from None
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in (a, b)):
        raise InvalidParameterError(f"{name} must be {text}, got {value!r}")
    a, b = float(a), float(b)
    above = low <= a if low_closed else low < a
    if not (math.isfinite(a) and math.isfinite(b) and above and a < b < high):
        raise ValueError(f"{name} must be {text}, got {value!r}")
    return a, b
