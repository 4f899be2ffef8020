"""Typed contracts between the layers: sensor batches, ground truth and observation layouts.

Gymnasium-free and pymunk-free (numpy only), so that the envs (producers), the wrappers, the
agents, the benchmarks and logged-data tools (consumers) share one definition instead of
dictionary keys and index numbers written in prose.

- :class:`SensorBatch`: every sensor sample an env took since its previous step (reset: one
  sample at t = 0), as float64 arrays with one row per sample. Envs put one in
  ``info["sensor"]``; consumers read it with :meth:`SensorBatch.of`.
- :class:`HandleTruth`: the AdmittanceHandle's ground truth aligned with its sensor samples
  (``info["truth"]``), for evaluation only.
- :class:`ProbeTruth`: the SlidingProbe's noise-free per-sample truth (``info["truth"]``).
- :class:`RecordBatch`: the records of the N sub-envs of a vector env stacked (NaN-padded),
  in a batched env's ``info["sensor"]``/``info["truth"]``; ``batch[i]`` is sub-env i's record.
- :class:`FeatureLayout`: named, ordered blocks of a flat observation vector. Envs and wrappers
  publish theirs as ``observation_layout``; controllers look blocks up by name, never by index.

Units are SI throughout (s, m, m/s, m/s², N). Sign conventions belong to the producing env and
are stated in its class docstring.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FeatureLayout",
    "HandleTruth",
    "ProbeTruth",
    "RecordBatch",
    "SensorBatch",
    "concatenate",
    "observation_layout",
]


def _as_rows(name: str, value: Any, n: int | None, dim: int | None) -> np.ndarray:
    """``value`` as a float64 (n, dim) array (or (n,) when ``dim`` is None); ValueError else."""
    arr = np.asarray(value, dtype=np.float64)
    want_ndim = 1 if dim is None else 2
    if arr.ndim != want_ndim:
        raise ValueError(f"{name} must be a {want_ndim}-D array, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} must have {n} rows (one per sample), got shape {arr.shape}")
    if dim is not None and arr.shape[1] != dim:
        raise ValueError(f"{name} must have {dim} columns, got shape {arr.shape}")
    return arr


class _Record:
    """Shared behaviour of the frozen array records: dict export and concatenation."""

    def as_dict(self) -> dict[str, np.ndarray]:
        """The present (not None) fields as a plain dict of arrays (for logging/datasets)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)  # type: ignore[arg-type]
            if getattr(self, f.name) is not None
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        """Inverse of :meth:`as_dict`; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; allowed {sorted(names)}")
        return cls(**dict(data))

    def __eq__(self, other: object) -> bool:
        """Same type and every field equal elementwise (NaN equal to NaN), shapes included."""
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if (a is None) != (b is None):
                return False
            if a is not None and not np.array_equal(a, b, equal_nan=True):
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  (mutable arrays inside)

    def __len__(self) -> int:
        return len(getattr(self, dataclasses.fields(self)[0].name))  # type: ignore[arg-type]


def concatenate(records: Sequence[Any]):
    """Join records of one type along the sample axis (a field absent in any is dropped)."""
    if not records:
        raise ValueError("records must be a non-empty sequence")
    cls = type(records[0])
    if any(type(r) is not cls for r in records):
        raise ValueError("records must all have the same type")
    out = {}
    for f in dataclasses.fields(cls):
        parts = [getattr(r, f.name) for r in records]
        if all(p is not None for p in parts):
            out[f.name] = np.concatenate(parts, axis=0)
        elif f.default is dataclasses.MISSING:
            raise ValueError(f"field {f.name} is required")
    return cls(**out)


@dataclass(frozen=True, eq=False)
class SensorBatch(_Record):
    """Sensor samples since the previous step: one row per sample, float64, SI units.

    Required: ``t`` (n,) s since reset, ``position`` (n, d) m, ``force`` (n, d) N. Optional
    (``None`` when the env has no such sensor): ``velocity`` (n, d) m/s, ``acceleration``
    (n, d) m/s², ``position_raw``/``force_raw`` (n, d) before any sensor filter, ``excitation``
    (n, d) N (a known robot probing force), ``assist`` (n, d) N (the total robot force applied
    at each sample, excitation included). Shapes are checked once, here.
    """

    t: np.ndarray
    position: np.ndarray
    force: np.ndarray
    velocity: np.ndarray | None = None
    acceleration: np.ndarray | None = None
    position_raw: np.ndarray | None = None
    force_raw: np.ndarray | None = None
    excitation: np.ndarray | None = None
    assist: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _as_rows("t", self.t, None, None)
        n = t.shape[0]
        pos = np.asarray(self.position, dtype=np.float64)
        if pos.ndim != 2:
            raise ValueError(f"position must be a 2-D array (n, d), got shape {pos.shape}")
        d = pos.shape[1]
        object.__setattr__(self, "t", t)
        for f in dataclasses.fields(self):
            if f.name == "t":
                continue
            value = getattr(self, f.name)
            if value is not None:
                object.__setattr__(self, f.name, _as_rows(f.name, value, n, d))

    @property
    def dim(self) -> int:
        """Number of Cartesian axes d."""
        return int(self.position.shape[1])

    @classmethod
    def of(cls, info: Mapping[str, Any]) -> SensorBatch:
        """The ``SensorBatch`` in ``info["sensor"]``; ``ValueError`` if absent or of other type."""
        batch = info.get("sensor") if isinstance(info, Mapping) else None
        if not isinstance(batch, cls):
            raise ValueError(
                "info['sensor'] must hold an impenv.contracts.SensorBatch (the sensor contract),"
                f" got {type(batch).__name__}"
            )
        return batch

    def velocity_or_zeros(self) -> np.ndarray:
        """``velocity``, or zeros when the env has no velocity sensor."""
        return np.zeros_like(self.position) if self.velocity is None else self.velocity

    def acceleration_or_zeros(self) -> np.ndarray:
        """``acceleration``, or zeros when the env has no acceleration sensor."""
        return np.zeros_like(self.position) if self.acceleration is None else self.acceleration

    def excitation_or_zeros(self) -> np.ndarray:
        """``excitation``, or zeros when the robot does not probe."""
        return np.zeros_like(self.position) if self.excitation is None else self.excitation


@dataclass(frozen=True, eq=False)
class HandleTruth(_Record):
    """AdmittanceHandle ground truth aligned with the sensor samples (evaluation only).

    ``x_d`` (n, d) m and ``xdot_d`` (n, d) m/s: the human's desired trajectory;
    ``force_true`` (n, d) N: the noise-free interaction force the human applies to the handle.
    """

    x_d: np.ndarray
    xdot_d: np.ndarray
    force_true: np.ndarray

    def __post_init__(self) -> None:
        xd = np.asarray(self.x_d, dtype=np.float64)
        if xd.ndim != 2:
            raise ValueError(f"x_d must be a 2-D array (n, d), got shape {xd.shape}")
        for name in ("x_d", "xdot_d", "force_true"):
            value = _as_rows(name, getattr(self, name), xd.shape[0], xd.shape[1])
            object.__setattr__(self, name, value)

    @classmethod
    def of(cls, info: Mapping[str, Any]) -> HandleTruth:
        """The ``HandleTruth`` in ``info["truth"]``; ``ValueError`` if absent or of other type."""
        truth = info.get("truth") if isinstance(info, Mapping) else None
        if not isinstance(truth, cls):
            raise ValueError(
                f"info['truth'] must hold a {cls.__name__}, got {type(truth).__name__}"
            )
        return truth


@dataclass(frozen=True, eq=False)
class ProbeTruth(_Record):
    """SlidingProbe noise-free truth per sensor sample (evaluation only).

    ``t`` (n,) s; ``position`` (n, d) m and ``velocity`` (n, d) m/s of the probe centre;
    ``force`` (n, d) N applied by the probe on the environment; ``gap`` (n,) m ball-surface
    distance (negative in contact); ``target`` (n, d) m, the PD target.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    force: np.ndarray
    gap: np.ndarray
    target: np.ndarray

    def __post_init__(self) -> None:
        t = _as_rows("t", self.t, None, None)
        n = t.shape[0]
        d = np.shape(self.position)[1] if np.ndim(self.position) == 2 else None
        if d is None:
            raise ValueError(
                f"position must be a 2-D array (n, d), got shape {np.shape(self.position)}"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "gap", _as_rows("gap", self.gap, n, None))
        for name in ("position", "velocity", "force", "target"):
            object.__setattr__(self, name, _as_rows(name, getattr(self, name), n, d))

    @classmethod
    def of(cls, info: Mapping[str, Any]) -> ProbeTruth:
        """The ``ProbeTruth`` in ``info["truth"]``; ``ValueError`` if absent or of other type."""
        truth = info.get("truth") if isinstance(info, Mapping) else None
        if not isinstance(truth, cls):
            raise ValueError(
                f"info['truth'] must hold a {cls.__name__}, got {type(truth).__name__}"
            )
        return truth


@functools.cache
def _field_names(kind: type) -> frozenset[str]:
    return frozenset(f.name for f in dataclasses.fields(kind))


class RecordBatch:
    """Per-sub-env records of one vector step (``SensorBatch`` or ``HandleTruth``), stacked.

    Each field is an array (N, n, ...) (``t``: (N, n)) or ``None``; sub-env ``i`` has
    ``count[i]`` valid samples (its first rows; the rest is NaN padding, e.g. after a reset
    in the same step). ``batch[i]`` is sub-env ``i``'s record, ``batch.position`` the stacked
    array.
    """

    def __init__(self, kind: type, count: np.ndarray, **arrays: np.ndarray | None) -> None:
        names = _field_names(kind)
        unknown = sorted(set(arrays) - names)
        if unknown:
            raise ValueError(f"unknown {kind.__name__} field(s) {unknown}")
        self.kind = kind
        self.count = np.asarray(count, dtype=np.intp)
        self.arrays = {k: v for k, v in arrays.items() if v is not None}

    def __len__(self) -> int:
        return int(self.count.shape[0])

    def __getattr__(self, name: str) -> np.ndarray | None:
        arrays = self.__dict__.get("arrays")
        if arrays is None or name.startswith("_"):
            raise AttributeError(name)
        if name in arrays:
            return arrays[name]
        if name in _field_names(self.__dict__["kind"]):
            return None
        raise AttributeError(f"{type(self).__name__} of {self.kind.__name__} has no {name!r}")

    def __getitem__(self, i: int):
        c = int(self.count[i])
        return self.kind(**{k: v[i, :c].copy() for k, v in self.arrays.items()})

    @classmethod
    def of(cls, info: dict[str, Any], key: str = "sensor") -> RecordBatch:
        """The batch in ``info[key]``; ``ValueError`` if absent or of another type."""
        value = info.get(key) if isinstance(info, dict) else None
        if not isinstance(value, cls):
            raise ValueError(
                f"info[{key!r}] must hold an impenv RecordBatch (batched sensor contract), got "
                f"{type(value).__name__}"
            )
        return value


@dataclass(frozen=True)
class FeatureLayout:
    """Named, ordered, contiguous blocks of a flat observation vector.

    ``blocks`` is a tuple of ``(name, size)``; :meth:`slice` gives a block's position, so a
    consumer indexes ``obs[..., layout.slice("intention_error")]`` and follows any change of
    the layout. Names are unique.
    """

    blocks: tuple[tuple[str, int], ...]

    def __post_init__(self) -> None:
        blocks = tuple((str(n), int(s)) for n, s in self.blocks)
        names = [n for n, _ in blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"layout block names must be unique, got {names}")
        if any(s < 1 for _, s in blocks):
            raise ValueError(f"layout block sizes must be >= 1, got {blocks}")
        object.__setattr__(self, "blocks", blocks)

    @property
    def size(self) -> int:
        """Total length of the observation vector."""
        return sum(s for _, s in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.blocks)

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def slice(self, name: str) -> slice:
        """Position of block ``name``; ``KeyError`` naming the available blocks if absent."""
        start = 0
        for n, s in self.blocks:
            if n == name:
                return slice(start, start + s)
            start += s
        raise KeyError(f"observation layout has no block {name!r}; blocks are {self.names}")

    def index(self, name: str) -> int:
        """Position of a block of size 1."""
        sl = self.slice(name)
        if sl.stop - sl.start != 1:
            raise ValueError(f"block {name!r} has size {sl.stop - sl.start}, not 1")
        return sl.start

    def extend(self, blocks: Iterable[tuple[str, int]]) -> FeatureLayout:
        """This layout followed by ``blocks`` (what a wrapper appends)."""
        return FeatureLayout((*self.blocks, *tuple(blocks)))


def observation_layout(env: Any, fallback_size: int | None = None) -> FeatureLayout:
    """The ``observation_layout`` published by ``env`` (outermost wrapper that has one).

    Works on gymnasium envs and wrappers (through ``get_wrapper_attr``) and on any object with
    an ``observation_layout`` attribute. Without one, a single block ``"env"`` of
    ``fallback_size`` entries if given, else ``ValueError``.
    """
    layout = getattr(env, "observation_layout", None)
    if layout is None and hasattr(env, "get_wrapper_attr"):
        try:
            layout = env.get_wrapper_attr("observation_layout")
        except AttributeError:
            layout = None
    if isinstance(layout, FeatureLayout):
        return layout
    if fallback_size is not None:
        return FeatureLayout((("env", int(fallback_size)),))
    raise ValueError(f"{type(env).__name__} publishes no observation_layout (FeatureLayout)")
