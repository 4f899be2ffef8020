"""Impedance perception on hostile input: shapes, non-finite and absurd samples, outliers,
bounded parameters, and a bounded hypothesis fuzz of whole streams."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from impenv.estimators.perception import DetectorConfig, DiscontinuityDetector, ImpedancePerception
from impenv.estimators.perception.synthetic import sliding_contact


def _run(d: int = 2, seed: int = 6, duration: float = 0.6):
    normal = np.array([0.0, 1.0]) if d == 2 else np.array([0.0, 0.3, 1.0])
    return sliding_contact(normal, 260.0, 0.41, seed=seed, duration=duration)


def _finite_outputs(est: ImpedancePerception) -> None:
    """Every output of the estimator is finite (fit arrays, surface fields, counters)."""
    fit = est.fit()
    for f in dataclasses.fields(fit):
        value = getattr(fit, f.name)
        if isinstance(value, np.ndarray | float):
            assert np.all(np.isfinite(value)), f.name
    s = est.surface()
    for f in dataclasses.fields(s):
        assert np.all(np.isfinite(getattr(s, f.name))), f.name
    if s.valid:
        assert abs(np.linalg.norm(s.normal) - 1.0) < 1e-9
    assert all(np.all(np.isfinite(a)) for a in est.sums)
    assert math.isfinite(est.weight_sum) and math.isfinite(est.time)


def _state(est: ImpedancePerception):
    return (est.n_samples, est.n_skipped, est.time, [a.copy() for a in est.sums], len(est.events))


@pytest.mark.parametrize(
    "bad",
    [np.zeros(3), np.zeros((1, 2)), np.zeros((2, 1)), 0.5, [[0.0, 0.0]], np.zeros(0)],
    ids=["(3,)", "(1,2)", "(2,1)", "scalar", "nested", "empty"],
)
def test_wrong_shapes_raise_before_touching_state(bad) -> None:
    run = _run()
    est = ImpedancePerception(2, run.dt)
    for p, f in zip(run.position[:200], run.force[:200], strict=True):
        est.update(p, f)
    before = _state(est)
    with pytest.raises(ValueError, match="position"):
        est.update(bad, run.force[200])
    with pytest.raises(ValueError, match="force"):
        est.update(run.position[200], bad)
    with pytest.raises(TypeError, match="position"):
        est.update(["a", "b"], run.force[200])
    after = _state(est)
    assert before[:3] == after[:3] and before[4] == after[4]
    for a, b in zip(before[3], after[3], strict=True):
        np.testing.assert_array_equal(a, b)


def test_absurd_sample_mid_stream_is_skipped_not_poisoning() -> None:
    """The reproducer of issue 10: update([1e6, 1e6], f) mid-stream (ZeroDivisionError before)."""
    run = _run(duration=1.0)
    est = ImpedancePerception(2, run.dt)
    ref = ImpedancePerception(2, run.dt)
    valid_after = []
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=True)):
        if i == 250:
            assert est.update(np.array([1e6, 1e6]), f) == 0
            assert est.update(p, np.array([1e6, 0.0])) == 0  # force above max_force
            assert est.update(np.array([1e200, 1e200]), f) == 0  # squares overflow: still skipped
            assert est.n_skipped == 3
        est.update(p, f)
        ref.update(p, f)
        if i > 250 and i % 10 == 0:
            _finite_outputs(est)
            valid_after.append(est.surface().valid)
    assert est.n_skipped == 3
    assert est.n_samples == ref.n_samples == len(run.position)
    assert est.time == pytest.approx(ref.time + 3 * run.dt)
    assert np.mean(valid_after) > 0.8  # the estimate recovers at once
    assert est.surface().stiffness == pytest.approx(ref.surface().stiffness, rel=0.05)


def test_outlier_thresholds_are_the_documented_ones() -> None:
    est = ImpedancePerception(2, 2e-3, max_force=100.0, max_speed=1.0, max_position=2.0)
    est.update(np.zeros(2), np.array([100.0, 0.0]))  # |f| = max_force: accepted
    est.update(np.zeros(2), np.array([0.0, -100.001]))  # above on one axis: skipped
    assert (est.n_samples, est.n_skipped) == (1, 1)
    est.update(np.array([1.9, 0.0]), np.zeros(2))  # history restarted: no jump test
    est.update(np.array([1.9 + 0.99 * 2e-3, 0.0]), np.zeros(2))  # 0.99 m/s: accepted
    est.update(np.array([1.9 + 3.0 * 2e-3, 0.0]), np.zeros(2))  # 1.005 m/s: skipped
    assert (est.n_samples, est.n_skipped) == (3, 2)
    est.update(np.array([2.0, 0.0]), np.zeros(2))  # |p| = max_position (restart): accepted
    est.update(np.array([2.001, 0.0]), np.zeros(2))  # |p| > max_position: skipped
    assert (est.n_samples, est.n_skipped) == (4, 3)


def test_a_true_jump_costs_one_sample() -> None:
    """A re-zeroed encoder (a real position jump) is not rejected forever."""
    run = _run(duration=1.0)
    est = ImpedancePerception(2, run.dt, detect=False)
    shift = np.array([0.5, 0.0])  # 0.5 m in one sample: far above max_speed · dt
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=True)):
        est.update(p + (shift if i >= 300 else 0.0), f)
    assert est.n_skipped == 1
    assert est.surface().valid


def test_finite_force_spike_does_not_poison() -> None:
    """A 1 kN spike (within max_force) opens an event and is forgotten, never NaN."""
    run = _run(duration=1.2)
    est = ImpedancePerception(2, run.dt)
    late = []
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=True)):
        est.update(p, f + (np.array([1e3, -1e3]) if i in (200, 201) else 0.0))
        if i % 10 == 0:
            _finite_outputs(est)
        if i > 450 and i % 10 == 0:
            late.append(est.surface().valid)
    assert est.n_skipped == 0
    assert np.mean(late) > 0.8


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_detector_survives_zero_forgetting_and_non_finite_input() -> None:
    det = DiscontinuityDetector(7, 2, 1e-6, DetectorConfig())
    x, y = np.ones(7), np.ones(2)
    for lam in (0.0, 1e-300, float("nan"), 2.0, 0.5):
        det.step(x, y, lam)  # was ZeroDivisionError for lam = 0
    det.step(np.full(7, np.inf), y, 1.0)
    det.step(x, np.array([np.nan, 0.0]), 1.0)
    assert det.skipped == 2
    assert np.all(np.isfinite(det.p)) and np.all(np.isfinite(det.theta))
    with pytest.raises(ValueError, match="shape"):
        det.step(np.ones(6), y, 1.0)


def test_constructor_is_fast_for_the_149_gib_reproducer() -> None:
    """ImpedancePerception(2, 0.002, filter_cutoff=1e-6) tried to allocate 149 GiB."""
    with pytest.raises(ValueError, match=r"filter_cutoff must be in \[0.05, 250\) Hz"):
        ImpedancePerception(2, 0.002, filter_cutoff=1e-6)
    est = ImpedancePerception(2, 0.002, filter_cutoff=0.05)  # the smallest allowed: 4e5 taps
    assert est.correlation > 1.0


_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-1e-2, 1e-2),
    st.sampled_from([0.0, 1e6, -1e6, 1e300, 5e-324]),
)


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
    database=None,
)
@given(
    d=st.sampled_from([2, 3]),
    start=st.integers(0, 300),
    edits=st.lists(
        st.tuples(
            st.integers(0, 299),
            st.sampled_from(["position", "force", "both", "shape", "type"]),
            st.lists(_value, min_size=3, max_size=3),
        ),
        max_size=12,
    ),
    scale=st.sampled_from([1.0, -1.0, 1e3, 1e-3]),
)
def test_fuzz_streams_give_clean_errors_or_finite_outputs(d, start, edits, scale) -> None:
    """Any stream of finite/non-finite/absurd samples: ValueError/TypeError at the boundary for
    wrong shapes/types, otherwise finite outputs; never another exception, never NaN."""
    run = _run(d, seed=start % 5, duration=0.6)
    pos, frc = run.position[start : start + 300].copy(), scale * run.force[start : start + 300]
    kinds = {i: (kind, np.array(v[:d])) for i, kind, v in edits}
    est = ImpedancePerception(d, run.dt)
    calls = 0
    for i, (p, f) in enumerate(zip(pos, frc, strict=True)):
        kind, v = kinds.get(i, (None, None))
        if kind == "position":
            p = v
        elif kind == "force":
            f = v
        elif kind == "both":
            p, f = v, v[::-1]
        try:
            if kind == "shape":
                est.update(np.append(p, v[0]), f)
            elif kind == "type":
                est.update(p, [str(x) for x in f])
            else:
                assert est.update(p, f) in (-1, 0, 1)
                calls += 1
        except (ValueError, TypeError):
            assert kind in ("shape", "type")
        if i % 50 == 49:
            _finite_outputs(est)
    assert est.n_samples + est.n_skipped == calls
    _finite_outputs(est)


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(
    name=st.sampled_from(
        [
            "dt",
            "soft_finger_stiffness",
            "halving_distance",
            "halving_time",
            "min_halving_samples",
            "holdoff",
            "filter_cutoff",
            "filter_order",
            "grid",
            "iterations",
            "max_force",
            "contact_force",
        ]
    ),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**12), 10**12),
        st.sampled_from([None, "auto", "1", True, [1.0]]),
    ),
)
def test_fuzz_constructor_clean_errors_or_a_working_estimator(name, value) -> None:
    """Any single parameter value: ValueError/TypeError naming it, or an estimator that runs."""
    try:
        est = ImpedancePerception(2, **({"dt": 2e-3} | {name: value}))
    except (ValueError, TypeError) as err:
        assert name in str(err)
        return
    run = _run(duration=0.2)
    for p, f in zip(run.position, run.force, strict=True):
        est.update(p, f)
    _finite_outputs(est)
