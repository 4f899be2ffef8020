"""The boundary checks of every estimator (pure numpy): configuration values and stream samples.

Configuration: the scalar checks (``as_real``, ``check_range``, ``check_positive``,
``check_int``, ``check_choice``, ``check_interval``, ...) are those of :mod:`impenv._checks`,
shared with the envs and re-exported here; this module adds the estimators' array checks. Each
``check_*`` returns the value in canonical form (float, int, float64 array) or raises
``ValueError`` whose message names the parameter and the allowed range (with its unit). A value
that is not a number at all raises :class:`InvalidParameterError` (a ``TypeError`` and a
``ValueError``). Integers may be given as integral floats (``4.0``), never as bools.

Stream samples are never raised on for their values: the caller screens them with
:func:`within_limits` against documented finite thresholds, skips the rows that fail (any
non-finite entry fails) and counts them. Wrong shapes are raised on by :func:`as_vector` and
:func:`as_batch` before any state changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from impenv._checks import (
    InvalidParameterError,
    as_real,
    as_real_array,
    check_choice,
    check_int,
    check_interval,
    check_nonnegative,
    check_optional_range,
    check_positive,
    check_range,
)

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


# --- arrays ----------------------------------------------------------------------------------
def as_vector(name: str, value: Any, dim: int, *, allow_row: bool = False) -> np.ndarray:
    """One sample: ``value`` as a float64 array of shape (dim,) (``allow_row``: a (1, dim) batch
    of one sample too); :class:`InvalidParameterError` unless real numbers, ``ValueError`` for
    another shape."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (dim,):
        return value  # the common case, checked cheaply
    arr = as_real_array(name, value, f"shape ({dim},)")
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
    arr = as_real_array(name, value, f"shape {want}")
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
    arr = as_real_array(name, value, f"shape (), ({dim},) or ({dim}, {dim})")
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
        arr = as_real_array(name, value, f"shape ({k},)")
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
