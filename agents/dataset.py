"""Evaluation episodes as Minari datasets, and their replay into the estimators.

``impenv-eval ... --dataset NAME-vN`` or :func:`record_dataset` writes every episode to a Minari
dataset (``minari`` is in the ``data`` extra and imported lazily). The dataset lives where
Minari keeps datasets (``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), is loaded
with ``minari.load_dataset(NAME-vN)`` and is stored in Minari's Arrow format (no HDF5 needed).

Per episode of T steps the dataset holds ``observations`` (T + 1, obs_dim), ``actions``,
``rewards``, ``terminations`` and ``truncations`` (T), and ``infos`` with T + 1 entries (the
reset info first):

Minari 0.5.4's Arrow storage does not read nested info dicts back, so nested entries are
flattened into ``"outer/inner"`` keys:

- ``infos["sensor/<field>"]``: the raw :class:`~impenv.contracts.SensorBatch` streams, one per
  present field (``sensor/t`` (T + 1, n_max) s, ``sensor/position``, ``sensor/force``, ...
  (T + 1, n_max, d)). A step
  holds a variable number of samples (the reset one, every step after it ``agent_dt /
  sample period``), so every step is padded to the dataset's largest count ``n_max`` with NaN
  and ``infos["sample_count"]`` (T + 1,) says how many rows are real. :func:`sensor_batches`
  undoes the padding and returns the exact float64 batches the live run produced.
- ``infos["truth/<field>"]``: the :class:`~impenv.contracts.HandleTruth` / :class:`ProbeTruth`
  per sample, padded the same way, its type in ``infos["truth_type"]`` (:func:`truths`).
- every other info entry with one fixed shape in every step (numbers, flags, strings, arrays,
  and the entries of dicts such as ``reward_terms/effort``, ``human_params/stiffness``,
  ``surface_estimate/normal``): the per-step
  ground truth (``x_d``, ``human_stiffness``, ``surface_normal``, ``stiffness``, ``friction``,
  ``in_contact``, ...). Entries whose length changes between steps (event lists) are left
  out; the per-step flags (``contact_event``, ``separation_event``) carry the events.

Minari's ``DataCollector`` needs jax (``minari[create]``) to buffer steps; the evaluation loop
already records whole episodes, so they are written with ``create_dataset_from_buffers``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from agents.metrics import Episode
from impenv.contracts import HandleTruth, ProbeTruth, SensorBatch

__all__ = [
    "check_dataset_id",
    "episode_buffer",
    "info_record",
    "record_dataset",
    "sensor_batches",
    "truths",
    "write_dataset",
]

#: Info keys that hold the array records, stored padded per step.
RECORD_KEYS = ("sensor", "truth")
COUNT_KEY = "sample_count"
TRUTH_TYPES = {"HandleTruth": HandleTruth, "ProbeTruth": ProbeTruth}


def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise ValueError(
            "datasets need minari: pip install 'impenv[data]' (the data extra)"
        ) from None
    return minari


def check_dataset_id(dataset_id: str) -> None:
    """Refuse a malformed id (Minari's ``(namespace/)name-vN``) or one that already exists."""
    minari = _minari()
    from minari.dataset.minari_dataset import DATASET_ID_RE
    from minari.storage.datasets_root_dir import get_dataset_path

    match = DATASET_ID_RE.fullmatch(str(dataset_id))
    if not match or match.group("version") is None:
        raise ValueError(
            f"--dataset {dataset_id!r} is not a Minari dataset id; use (namespace/)name-vN with "
            "letters, digits, '-' and '_', e.g. impenv/handle-intention-v0"
        )
    path = get_dataset_path(dataset_id)
    if path.exists():
        raise ValueError(
            f"dataset {dataset_id} already exists at {path}; choose another name or version, or "
            f"delete it (minari.delete_dataset({dataset_id!r}))"
        )
    del minari


# ----------------------------------------------------------------------------- writing
def _value(v: Any) -> Any:
    """A storable per-step value (number, flag, string, array or dict of them), else None."""
    if isinstance(v, dict):
        out = {k: x for k, x in ((str(k), _value(x)) for k, x in v.items()) if x is not None}
        return out or None
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v)
    if isinstance(v, str):
        return v
    if isinstance(v, np.ndarray | list | tuple):
        try:
            arr = np.asarray(v)
        except ValueError:
            return None
        if arr.dtype.kind not in "biuf" or arr.size == 0:
            return None
        if arr.ndim == 0:
            return _value(arr.item())
        return arr.astype(np.float64) if arr.dtype.kind in "iuf" else arr.astype(bool)
    return None


def _signature(v: Any) -> Any:
    if isinstance(v, dict):
        return tuple(sorted((k, _signature(x)) for k, x in v.items()))
    if isinstance(v, np.ndarray):
        return ("array", v.dtype.kind, v.shape)
    return type(v).__name__


def info_record(info: Mapping[str, Any]) -> dict[str, Any]:
    """One info as storable per-step values; the ``sensor``/``truth`` records as dicts of arrays
    (unpadded) plus the truth's type name under ``truth_type``."""
    out: dict[str, Any] = {}
    for key, v in info.items():
        if key == "sensor":
            out["sensor"] = SensorBatch.of(info).as_dict()
        elif key == "truth" and type(v).__name__ in TRUTH_TYPES:
            out["truth"] = v.as_dict()
            out["truth_type"] = type(v).__name__
        else:
            value = _value(v)
            if value is not None:
                out[str(key)] = value
    return out


def _common(records: Sequence[dict[str, Any]]) -> list[str]:
    """Keys (other than the padded records) with one signature in every record."""
    keys = [k for k in records[0] if k not in RECORD_KEYS]
    return [
        k
        for k in keys
        if all(k in r for r in records) and len({_signature(r[k]) for r in records}) == 1
    ]


def _stack_values(values: list[Any]) -> Any:
    first = values[0]
    if isinstance(first, dict):
        return {k: _stack_values([v[k] for v in values]) for k in first}
    if isinstance(first, np.ndarray):
        return np.stack(values)
    return list(values)  # scalars and strings: Minari's Arrow storage wants a list


def _pad(rows: list[np.ndarray], n_max: int) -> np.ndarray:
    """Stack per-step (n_k, ...) arrays into (T + 1, n_max, ...) with NaN padding."""
    shape = (len(rows), n_max, *rows[0].shape[1:])
    out = np.full(shape, np.nan)
    for k, r in enumerate(rows):
        out[k, : len(r)] = r
    return out


@dataclasses.dataclass
class _Pending:
    """One episode's arrays before the dataset-wide padding (see :func:`write_dataset`)."""

    episode_id: int
    seed: int
    observations: np.ndarray
    actions: np.ndarray
    rewards: list[float]
    terminations: list[bool]
    truncations: list[bool]
    infos: dict[str, Any]
    records: dict[str, list[dict[str, np.ndarray]]]
    counts: list[int]


def episode_buffer(ep: Episode, episode_id: int, action_space: gym.Space) -> _Pending:
    """The storable arrays of one recorded :class:`~agents.metrics.Episode` (padding is done
    for the whole dataset by :func:`write_dataset`)."""
    if len(ep.infos) != len(ep.obs) or len(ep.actions) + 1 != len(ep.obs):
        raise ValueError("episode has inconsistent obs/actions/infos lengths")
    records = [info_record(i) for i in ep.infos]
    keys = _common(records)
    counts = [len(r["sensor"]["t"]) for r in records]
    rec = {
        name: [r[name] for r in records] for name in RECORD_KEYS if all(name in r for r in records)
    }
    dtype = getattr(action_space, "dtype", np.float32)
    terminations = list(ep.terminations) or [False] * len(ep.actions)
    truncations = list(ep.truncations) or [False] * len(ep.actions)
    if truncations and not (terminations[-1] or truncations[-1]):
        truncations[-1] = True  # cut by max_steps: the episode did not end, it was truncated
    return _Pending(
        episode_id=episode_id,
        seed=int(ep.seed),
        observations=np.asarray(ep.obs),
        actions=np.asarray(ep.actions, dtype=dtype).reshape(len(ep.actions), -1),
        rewards=[float(r) for r in ep.rewards],
        terminations=[bool(x) for x in terminations],
        truncations=[bool(x) for x in truncations],
        infos={k: _stack_values([r[k] for r in records]) for k in keys},
        records=rec,
        counts=counts,
    )


def write_dataset(
    dataset_id: str,
    episodes: Sequence[_Pending],
    env: gym.Env,
    algorithm_name: str | None = None,
    description: str | None = None,
) -> Any:
    """Write ``episodes`` (from :func:`episode_buffer`) as the Minari dataset ``dataset_id``.

    Every step's sensor and truth records are padded to the largest sample count of the whole
    dataset, and only info keys present with one shape in every episode are kept.
    """
    if not episodes:
        raise ValueError("episodes must be non-empty")
    minari = _minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    check_dataset_id(dataset_id)
    n_max = max(max(e.counts) for e in episodes)
    names = [n for n in RECORD_KEYS if all(n in e.records for e in episodes)]
    fields = {
        n: [
            f
            for f in episodes[0].records[n][0]
            if all(f in r for e in episodes for r in e.records[n])
        ]
        for n in names
    }
    shared = [
        k
        for k in episodes[0].infos
        if all(k in e.infos for e in episodes)
        and len({_signature(_first(e.infos[k])) for e in episodes}) == 1
    ]
    buffers = []
    for e in episodes:
        infos: dict[str, Any] = _flatten({k: e.infos[k] for k in shared})
        infos[COUNT_KEY] = [int(c) for c in e.counts]
        for n in names:
            for f in fields[n]:
                infos[f"{n}/{f}"] = _pad([r[f] for r in e.records[n]], n_max)
        buffers.append(
            EpisodeBuffer(
                id=e.episode_id,
                seed=e.seed,
                observations=e.observations,
                actions=e.actions,
                rewards=e.rewards,
                terminations=e.terminations,
                truncations=e.truncations,
                infos=infos,
            )
        )
    spec = env.spec
    try:
        if spec is not None:
            spec.to_json()
    except (TypeError, ValueError, gym.error.Error):
        spec = env.unwrapped.spec  # wrapper arguments that JSON cannot hold
    return minari.create_dataset_from_buffers(
        dataset_id=dataset_id,
        buffer=buffers,
        env=spec,
        eval_env=spec,
        observation_space=env.observation_space,
        action_space=env.action_space,
        algorithm_name=algorithm_name,
        author="impenv",
        author_email="none",
        code_permalink="agents/dataset.py",
        description=description,
        data_format="arrow",
    )


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level of ``"outer/inner"`` keys."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}/"))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _first(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _first(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return v[0]
    return v[0]


def record_dataset(
    dataset_id: str,
    env_id: str,
    policy: str = "passive",
    episodes: int = 1,
    env_kwargs: dict | None = None,
    seed: int = 0,
    max_steps: int | None = None,
    policy_kwargs: dict | None = None,
    wrapper_kwargs: dict | None = None,
    *,
    trust_pickle: bool = False,
    description: str | None = None,
) -> Any:
    """Run ``episodes`` evaluation episodes (as ``impenv-eval``) and return the written
    ``minari.MinariDataset`` ``dataset_id``."""
    from agents.evaluate import evaluate

    check_dataset_id(dataset_id)
    evaluate(
        env_id,
        policy,
        episodes,
        env_kwargs,
        seed,
        max_steps,
        policy_kwargs,
        wrapper_kwargs,
        trust_pickle=trust_pickle,
        dataset=dataset_id,
        dataset_description=description,
    )
    return _minari().load_dataset(dataset_id)


# ----------------------------------------------------------------------------- replay
def _infos(episode: Any) -> Mapping[str, Any]:
    infos = getattr(episode, "infos", episode)
    if not isinstance(infos, Mapping) or COUNT_KEY not in infos:
        raise ValueError(
            "episode must be a Minari EpisodeData (or its infos) written by agents.dataset"
        )
    return infos


def _unpad(infos: Mapping[str, Any], name: str) -> list[dict[str, np.ndarray]]:
    """The per-step rows of the padded record ``name`` (``sensor`` or ``truth``)."""
    prefix = f"{name}/"
    group = {k[len(prefix) :]: np.asarray(v) for k, v in infos.items() if k.startswith(prefix)}
    if not group:
        raise ValueError(f"the episode holds no {name} record")
    counts = np.asarray(infos[COUNT_KEY])
    return [
        {f: np.asarray(a[k, : int(n)], dtype=np.float64) for f, a in group.items()}
        for k, n in enumerate(counts)
    ]


def sensor_batches(episode: Any) -> list[SensorBatch]:
    """The :class:`SensorBatch` of every step of a stored episode (T + 1, the reset one first),
    exactly as the live env produced them."""
    return [SensorBatch(**rows) for rows in _unpad(_infos(episode), "sensor")]


def truths(episode: Any) -> list[HandleTruth | ProbeTruth]:
    """The per-sample ground truth of every step of a stored episode (T + 1)."""
    infos = _infos(episode)
    if "truth_type" not in infos:
        raise ValueError("the episode holds no per-sample truth")
    cls = TRUTH_TYPES[str(np.asarray(infos["truth_type"])[0])]
    return [cls(**rows) for rows in _unpad(infos, "truth")]
