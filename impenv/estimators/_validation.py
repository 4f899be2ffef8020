"""The boundary checks of every estimator (pure numpy): configuration values and stream samples.

Configuration: each ``check_*`` returns the value in canonical form (float, int, float64
array) or raises ``ValueError`` whose message names the parameter and the allowed range (with
its unit). A value that is not a number at all (a string, ``None``, a bool, an array of
strings or objects) raises :class:`InvalidParameterError`, which is a ``TypeError`` and also a
``ValueError`` (as in scikit-learn), so a caller that catches configuration errors as
``ValueError`` sees it too. Integers may be given as integral floats (``4.0``), never as bools.

Stream samples are never raised on for their values: the caller screens them with
:func:`within_limits` against documented finite thresholds, skips the rows that fail (any
non-finite entry fails) and counts them. Wrong shapes are raised on by :func:`as_vector` and
:func:`as_batch` before any state changes.

The envs have their own checks (``impenv.envs.config``); the estimators do not import them.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any, Literal

import numpy as np

__all__ = [
    "InvalidParameterError",
    "as_batch",
    "as_real",
    "as_vector",
    "check_choice",
    "check_int",
    "check_interval",
    "check_limits",
    "check_matrix",
    "check_nonnegative",
    "check_optional_range",
    "check_positive",
    "check_range",
    "within_limits",
]

_REAL_KINDS = "iuf"  # numpy dtype kinds accepted as real numbers (bool, str, object are not)


class InvalidParameterError(ValueError, TypeError):
    """A parameter that is not a real number (or array of them) where one is required."""


# --- scalars ---------------------------------------------------------------------------------
def as_real(name: str, value: Any, expected: str = "") -> float:
    """``value`` as a float; :class:`InvalidParameterError` naming ``name`` (and ``expected``,
    the allowed range) unless a real number: Python or numpy int/float, not bool or str."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        what = f" ({expected})" if expected else ""
        raise InvalidParameterError(f"{name} must be a real number{what}, got {value!r}")
    return float(value)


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
    above = v > low if low_open else v >= low
    below = v < high if high_open else v <= high
    if not (math.isfinite(v) and above and below):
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


def check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    """``value`` as an int in [low, high] (``high`` None: no upper bound); integral floats are
    accepted, bools and other non-numbers are not (:class:`InvalidParameterError`)."""
    span = f">= {low}" if high is None else f"in [{low}, {high}]"
    message = f"{name} must be an integer {span}, got {value!r}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidParameterError(message)
    if not isinstance(value, numbers.Integral) and not float(value).is_integer():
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
    name: str, value: Any, low: float, high: float, *, unit: str = "", note: str = ""
) -> tuple[float, float]:
    """A pair ``(a, b)`` of finite floats with ``low < a < b < high`` (an infinite end,
    ``±math.inf``, is no bound), e.g. a frequency band; ``ValueError`` naming ``name`` and the
    bounds."""
    left = f"{low:g} < " if math.isfinite(low) else ""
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
    if not (math.isfinite(a) and math.isfinite(b) and low < a < b < high):
        raise ValueError(f"{name} must be {text}, got {value!r}")
    return a, b


# --- arrays ----------------------------------------------------------------------------------
def _real_array(name: str, value: Any, expected: str) -> np.ndarray:
    """``value`` as a numpy array of a real dtype (not yet converted), else
    :class:`InvalidParameterError` naming ``name`` and the ``expected`` form."""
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


def as_vector(name: str, value: Any, dim: int, *, allow_row: bool = False) -> np.ndarray:
    """One sample: ``value`` as a float64 array of shape (dim,) (``allow_row``: a (1, dim) batch
    of one sample too); :class:`InvalidParameterError` unless real numbers, ``ValueError`` for
    another shape."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (dim,):
        return value  # the common case, checked cheaply
    arr = _real_array(name, value, f"shape ({dim},)")
    if allow_row and arr.shape == (1, dim):
        arr = arr[0]
    if arr.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},), got {arr.shape}")
    return arr.astype(np.float64, copy=False)


def as_batch(
    name: str, value: Any, dim: int | None, n: int | None = None, *, allow_single: bool = False
) -> np.ndarray:
    """Rows of a signal as float64: shape (n, dim), or (n,) when ``dim`` is None; ``n`` None:
    any row count. ``allow_single``: one sample ((dim,), or a scalar when ``dim`` is None) is
    one row. :class:`InvalidParameterError` unless real numbers, ``ValueError`` for another
    shape or row count."""
    rows = "n" if n is None else str(n)
    if dim is None:
        want = f"({rows},)" + (" or a scalar" if allow_single else "")
    else:
        want = f"({rows}, {dim})" + (f" or ({dim},)" if allow_single else "")
    arr = _real_array(name, value, f"shape {want}")
    if allow_single and arr.shape == (() if dim is None else (dim,)):
        arr = arr.reshape(1) if dim is None else arr[None]
    ok = arr.ndim == 1 if dim is None else arr.ndim == 2 and arr.shape[1] == dim
    if not ok or (n is not None and arr.shape[0] != n):
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    return arr.astype(np.float64, copy=False)


def check_matrix(
    name: str,
    value: Any,
    dim: int,
    *,
    diagonal: Literal["positive", "nonnegative"] = "positive",
) -> np.ndarray:
    """A scalar (× identity), ``dim`` per-axis values (diagonal) or a symmetric (dim, dim) matrix,
    finite, with a positive (or non-negative) diagonal -> the symmetrised (dim, dim) float64
    matrix; ``ValueError`` naming ``name`` and the allowed forms otherwise."""
    op, word = (">", "positive") if diagonal == "positive" else (">=", "non-negative")
    message = (
        f"{name} must be a finite number {op} 0, {dim} such values or a symmetric ({dim}, {dim}) "
        f"matrix with a {word} diagonal"
    )
    arr = _real_array(name, value, f"shape (), ({dim},) or ({dim}, {dim})")
    arr = arr.astype(np.float64, copy=False)
    if arr.ndim == 0:
        arr = np.full(dim, float(arr))
    if arr.shape == (dim,):
        arr = np.diag(arr)
    if arr.shape != (dim, dim) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{message}, got {value!r}")
    diag = np.diag(arr)
    bad_diag = np.any(diag <= 0) if diagonal == "positive" else np.any(diag < 0)
    if bad_diag or not np.allclose(arr, arr.T):
        raise ValueError(f"{message}, got {value!r}")
    return 0.5 * (arr + arr.T)


# --- sample screening ------------------------------------------------------------------------
def check_limits(name: str, value: Any, labels: Sequence[str]) -> np.ndarray:
    """Screening thresholds: one finite float > 0 per label (e.g. ``("x", "ẋ")``) -> (k,)
    float64 array; ``ValueError`` naming ``name`` and the labels otherwise."""
    k = len(labels)
    message = f"{name} must be {k} finite numbers > 0 ({', '.join(labels)}), got {value!r}"
    try:
        arr = _real_array(name, value, f"shape ({k},)")
    except InvalidParameterError:
        raise InvalidParameterError(message) from None
    arr = arr.astype(np.float64, copy=False)
    if arr.shape != (k,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(message)
    return arr


def within_limits(values: np.ndarray, limits: float | np.ndarray) -> np.ndarray:
    """Which samples pass the screening: ``|entry| <= limit`` for every entry, so a non-finite
    entry fails. ``values`` (n, k) -> (n,) bool rows (``limits`` a scalar or per column (k,));
    (n,) -> (n,) per entry. ``limits`` must be finite (see :func:`check_limits`); the caller
    skips and counts the failing samples."""
    ok = np.abs(values) <= limits
    return ok.all(axis=1) if ok.ndim == 2 else ok
