"""Aggregate statistics over seeds: rliable IQM and mean with stratified bootstrap intervals.

Scores are arrays ``(n_runs, n_tasks)``: one row per seed (run), one column per task (here an
env variant; a single column for one table cell). Point estimates are rliable's
``aggregate_iqm`` (the mean of the middle 50 % of all scores, ``scipy.stats.trim_mean`` with 25 %
cut per side: with fewer than 4 runs per task nothing is cut and the IQM equals the mean) and
``aggregate_mean`` (the mean over tasks of the per-task means). Their intervals are rliable's
percentile stratified bootstrap (``rliable.library.get_interval_estimates``: runs resampled with
replacement within each task).

A percentile bootstrap over a handful of seeds is too narrow (it cannot see beyond the values it
resamples), so :func:`student_t_interval` gives the classical t interval of the mean next to it;
``tests/agents/test_sweep.py`` measures the coverage of both on normal data.

rliable 1.2 draws its resampling indices from NumPy's *global* generator, whatever its
``random_state`` argument says; :func:`interval_estimates` therefore seeds that generator for the
call and restores its previous state, so a fixed ``seed`` gives identical intervals wherever it
runs.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Interval:
    """A point estimate and its two-sided confidence interval (``None`` if undefined)."""

    value: float
    low: float | None
    high: float | None


@dataclass(frozen=True)
class Aggregate:
    """Statistics of one score array over its runs (seeds).

    ``n`` counts the finite runs used; ``n_nonfinite`` the runs dropped because a score was
    NaN/inf (reported, never averaged in). Intervals are ``None`` with fewer than 2 runs.
    """

    n: int
    n_nonfinite: int
    iqm: Interval
    mean: Interval
    mean_t: Interval
    std: float | None
    confidence: float


@contextlib.contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    """Seed ``np.random`` (the legacy global generator) inside the block, then restore it."""
    state = np.random.get_state()  # noqa: NPY002 (rliable uses the legacy global generator)
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _as_scores(scores: np.ndarray | list) -> np.ndarray:
    """``scores`` as float64 ``(n_runs, n_tasks)``; a 1-D array is one task."""
    arr = np.asarray(scores, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise ValueError(f"scores must be (n_runs,) or (n_runs, n_tasks), got shape {arr.shape}")
    return arr


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")


def interval_estimates(
    scores: np.ndarray | list,
    reps: int = 5000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[Interval, Interval]:
    """IQM and mean of ``scores`` ``(n_runs, n_tasks)`` with percentile stratified bootstrap
    intervals from rliable (``reps`` resamples); all scores must be finite and ``n_runs >= 2``."""
    from rliable import library, metrics

    arr = _as_scores(scores)
    _check_confidence(confidence)
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    if arr.shape[0] < 2:
        raise ValueError(f"a bootstrap interval needs >= 2 runs, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("scores must be finite (drop non-finite runs first)")

    def both(s: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(s), metrics.aggregate_mean(s)])

    with _global_numpy_seed(seed):
        points, intervals = library.get_interval_estimates(
            {"scores": arr},
            both,
            reps=reps,
            confidence_interval_size=confidence,
            method="percentile",
        )
    point, ci = points["scores"], intervals["scores"]  # ci: (2 bounds, 2 statistics)
    return (
        Interval(float(point[0]), float(ci[0, 0]), float(ci[1, 0])),
        Interval(float(point[1]), float(ci[0, 1]), float(ci[1, 1])),
    )


def student_t_interval(values: np.ndarray | list, confidence: float = 0.95) -> Interval:
    """Mean of ``values`` (n,) with the two-sided Student-t interval ``m ± t_{n-1} s / √n``
    (``None`` bounds for n < 2); exact for normal data."""
    from scipy import stats

    _check_confidence(confidence)
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("values must not be empty")
    if not np.all(np.isfinite(x)):
        raise ValueError("values must be finite")
    mean = float(np.mean(x))
    if x.size < 2:
        return Interval(mean, None, None)
    half = float(stats.t.ppf(0.5 + confidence / 2.0, x.size - 1) * np.std(x, ddof=1))
    half /= np.sqrt(x.size)
    return Interval(mean, mean - half, mean + half)


def aggregate(
    scores: np.ndarray | list,
    reps: int = 5000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Aggregate:
    """All statistics of ``scores`` ``(n_runs, n_tasks)``. Runs with any non-finite score are
    dropped and counted; with fewer than 2 finite runs the intervals are ``None``. The t
    interval is over the runs' task-mean scores."""
    arr = _as_scores(scores)
    _check_confidence(confidence)
    finite = np.all(np.isfinite(arr), axis=1)
    arr, dropped = arr[finite], int(np.count_nonzero(~finite))
    n = arr.shape[0]
    if n == 0:
        raise ValueError(f"no finite runs to aggregate ({dropped} non-finite)")
    run_means = arr.mean(axis=1)
    mean_t = student_t_interval(run_means, confidence)
    if n < 2:
        from rliable import metrics

        iqm = Interval(float(metrics.aggregate_iqm(arr)), None, None)
        mean = Interval(float(metrics.aggregate_mean(arr)), None, None)
        return Aggregate(n, dropped, iqm, mean, mean_t, None, confidence)
    iqm, mean = interval_estimates(arr, reps=reps, confidence=confidence, seed=seed)
    std = float(np.std(run_means, ddof=1))
    return Aggregate(n, dropped, iqm, mean, mean_t, std, confidence)
