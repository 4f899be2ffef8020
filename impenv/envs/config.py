"""Configuration helpers shared by the environments: parameter tables and the action check.

Every env (and every simulated human) declares its config keys once in a parameter table
(:class:`Param`: default, rule, doc with the unit); ``default_config()`` is derived from it and
:func:`validate` checks a merged config against it, naming the key and the allowed range. User
overrides are merged with :func:`merge_config`, which rejects unknown keys instead of swallowing
typos. The rules bound every value, so no single argument can drive an unbounded allocation.
The scalar checks themselves (range, positive, integer, choice) are those of
:mod:`impenv._checks`, shared with the estimators.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from impenv._checks import check_array_range, check_int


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


# --- declarative parameter tables --------------------------------------------------------------
# Every env (and every human) declares its config keys once, as a table ``{key: Param(default,
# rule, doc)}``; ``defaults(table)`` gives the default config and ``validate(table, cfg)`` checks a
# merged config against the rules, raising ValueError naming the key and the allowed range.


class NonFiniteStateError(ValueError, RuntimeError):
    """The simulation produced a non-finite state (the physics diverged); the message names the
    cause. A ValueError (the configuration is numerically unusable) and a RuntimeError."""


@dataclass(frozen=True)
class Real:
    """Finite real numbers in an interval; ``shapes`` lists the allowed array shapes."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    shapes: tuple[tuple[int, ...], ...] = ((),)

    def check(self, name: str, value: Any) -> None:
        check_array_range(
            name,
            value,
            self.low,
            self.high,
            shapes=self.shapes,
            low_open=self.low_open,
            high_open=self.high_open,
        )


@dataclass(frozen=True)
class Integer:
    """Integers (not bool) in [low, high]."""

    low: int
    high: int

    def check(self, name: str, value: Any) -> None:
        check_int(name, value, self.low, self.high, allow_float=False)


@dataclass(frozen=True)
class Flag:
    """``True`` or ``False``."""

    def check(self, name: str, value: Any) -> None:
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be True or False, got {value!r}")


@dataclass(frozen=True)
class Check:
    """A custom validator ``func(name, value)`` that raises ValueError (e.g. nested dicts)."""

    func: Any
    text: str = ""

    def check(self, name: str, value: Any) -> None:
        self.func(name, value)


@dataclass(frozen=True)
class Param:
    """One config key: its default, its rule (Real, Integer, Flag, Check) and a doc string with
    the unit."""

    default: Any
    rule: Any
    doc: str = ""


def defaults(table: Mapping[str, Param]) -> dict[str, Any]:
    """The default config of a parameter table."""
    return {key: p.default for key, p in table.items()}


def validate(table: Mapping[str, Param], cfg: Mapping[str, Any]) -> None:
    """Check every key of ``table`` in ``cfg`` against its rule (ValueError naming the key)."""
    for key, p in table.items():
        p.rule.check(key, cfg[key])


def bounded_ratio(name: str, slow: float, fast: float, max_ratio: int) -> int:
    """The integer ratio ``slow / fast`` (>= 1 and <= ``max_ratio``), else ValueError naming
    ``name``: bounds the per-step sample count (and so every per-step allocation)."""
    ratio = slow / fast
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * ratio:
        raise ValueError(
            f"{name} must be a positive integer multiple of the faster period, got {slow!r} "
            f"and {fast!r}"
        )
    if n > max_ratio:
        raise ValueError(
            f"{name}: at most {max_ratio} substeps per period are allowed, got {n} "
            f"({slow!r} / {fast!r})"
        )
    return n
