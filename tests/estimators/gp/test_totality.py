"""IntentionEstimator is total: shape errors before any state change, absurd samples skipped and
counted, no poisoning, no division by zero, compact faithful copies; hypothesis fuzz."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from simulated_human import multisine, simulate_human

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.gp.estimator import GP_PERIOD
from impenv.estimators.gp.validation import SAMPLE_LIMITS

HUMAN = (np.array([1.5, 1.5]), np.array([10.0, 12.0]), np.array([120.0, 150.0]))


@pytest.fixture(scope="module")
def data():
    n = int(1.3 * 2 * np.pi / 2.618 / 1e-3)
    e = multisine(n)
    return (*simulate_human(*HUMAN, periods=1.3, excitation=e, seed=4)[:5], e)


def _state(est):
    return (est.n_samples, est.n_skipped, est._calls)


@pytest.mark.parametrize(
    "kwargs", [{}, {"sparse": False}, {"impedance": "identify"}, {"theta": "position"}]
)
def test_bad_shapes_raise_before_touching_state(data, kwargs):
    _t, X, V, A, U, E = data
    est = IntentionEstimator(**kwargs)
    est.update(X[0], V[0], A[0], U[0], excitation=E[0])
    before = _state(est)
    bad = [
        lambda: est.update(X[:2], V[0], A[0], U[0]),
        lambda: est.update(X[0], V[0], A[0], [1.0, 2.0, 3.0]),
        lambda: est.update(X[0], V[0], A[0], U[0], excitation=[1.0]),
        lambda: est.update_batch(X[:5], V[:4], A[:5], U[:5]),
        lambda: est.fit(X[:5], V[:5], A[:5], U[:6]),
        lambda: est.predict_force(np.zeros((4, 1)), np.zeros((4, 1))),
        lambda: est.predict_desired(np.zeros((3, 3)), np.zeros((3, 3))),
        lambda: est.predict_force(np.zeros((2, 2)), np.zeros((3, 2))),
        lambda: est.update(X[0], V[0], A[0], "force"),
    ]
    for call in bad:
        with pytest.raises(ValueError):
            call()
        assert _state(est) == before


def test_predict_force_of_4x1_inputs_is_rejected_not_reshaped():
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        IntentionEstimator().predict_force(np.zeros((4, 1)), np.zeros((4, 1)))


@pytest.mark.parametrize("kwargs", [{}, {"sparse": False}, {"model": "naive"}])
def test_absurd_prediction_rows_give_nan_without_raising(kwargs):
    est = IntentionEstimator(**kwargs)
    mean, var = est.predict_force([[1e200, 1e200], [0.01, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    assert np.all(np.isnan(mean[0])) and np.all(np.isnan(var[0]))
    assert np.all(np.isfinite(mean[1])) and np.all(var[1] > 0)


@pytest.mark.parametrize("kwargs", [{}, {"sparse": False}, {"impedance": "identify"}])
def test_one_absurd_update_is_skipped_and_does_not_poison(data, kwargs):
    _t, X, V, A, U, E = data
    est = IntentionEstimator(**kwargs)
    for k in range(0, 200, 10):
        est.update(X[k], V[k], A[k], U[k], excitation=E[k])
    n = est.n_samples
    assert not est.update(X[200], [1e200, 0.0], A[200], U[200], excitation=E[200])
    assert not est.update(X[200], V[200], A[200], [np.nan, 0.0])
    assert est.n_samples == n and est.n_skipped == 2
    for k in range(210, 400, 10):
        assert est.update(X[k], V[k], A[k], U[k], excitation=E[k])
    mean, var = est.predict_desired(X[390], V[390])
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var > 0)


def test_three_axes_sparse_is_rejected_clearly_and_exact_constructs():
    with pytest.raises(ValueError, match="sparse grid"):
        IntentionEstimator(dim=3)
    est = IntentionEstimator(dim=3, sparse=False)
    rng = np.random.default_rng(0)
    for _ in range(20):
        est.update(rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3), None, rng.normal(0, 1, 3))
    mean, var = est.predict_desired(np.zeros(3), np.zeros(3))
    assert mean.shape == (1, 3) and np.all(np.isfinite(var))
    small = IntentionEstimator(dim=3, n_centres=2, n_position=2, n_velocity=2)
    assert small.predict_force(np.zeros(3), np.zeros(3))[0].shape == (1, 3)


@pytest.mark.parametrize(
    "kwargs", [{}, {"impedance": "identify"}, {"sparse": False, "max_points": 300}]
)
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_copies_continue_bit_identically_and_stay_small(data, kwargs, how):
    _t, X, V, A, U, E = data
    est = IntentionEstimator(**kwargs)
    est.update_batch(X[:1500], V[:1500], A[:1500], U[:1500], excitation=E[:1500])
    blob = pickle.dumps(est)
    clone = pickle.loads(blob) if how == "pickle" else copy.deepcopy(est)
    assert len(blob) < 1_500_000  # the derived K_UU / K_UU⁻¹ are rebuilt, not stored
    for e in (est, clone):
        e.update_batch(X[1500:], V[1500:], A[1500:], U[1500:], excitation=E[1500:])
    for f in ("predict_force", "predict_desired"):
        a, b = getattr(est, f)(X[::97], V[::97]), getattr(clone, f)(X[::97], V[::97])
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    est.reset()
    clone.reset()
    np.testing.assert_array_equal(
        est.predict_force(X[:3], V[:3])[1], clone.predict_force(X[:3], V[:3])[1]
    )


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)
big = st.one_of(st.floats(-0.2, 0.2), finite, st.sampled_from([1e200, -1e200, 0.0, 1e-300]))
row = st.lists(big, min_size=2, max_size=2)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    stream=st.lists(st.tuples(row, row, row, row, row), min_size=1, max_size=25),
    query=st.lists(st.tuples(row, row), min_size=1, max_size=4),
    mode=st.sampled_from(["sparse", "exact", "identify", "position"]),
)
def test_fuzz_streams_never_raise_and_never_poison(stream, query, mode):
    kw = {
        "sparse": {},
        "exact": {"sparse": False},
        "identify": {"impedance": "identify"},
        "position": {"theta": "position"},
    }[mode]
    est = IntentionEstimator(**kw)
    for x, v, a, u, e in stream:
        accepted = est.update(x, v, a, u, excitation=e)
        arr = np.array([x, v, a, u])
        lim = np.array([SAMPLE_LIMITS[k] for k in ("x", "xdot", "xddot", "u")])[:, None]
        assert accepted == bool(np.all(np.isfinite(arr) & (np.abs(arr) <= lim)))
    assert est.n_samples + est.n_skipped == len(stream)
    Xq = np.array([q[0] for q in query])
    Vq = np.array([q[1] for q in query])
    good = np.all(np.isfinite(Xq) & (np.abs(Xq) <= 10), 1) & np.all(
        np.isfinite(Vq) & (np.abs(Vq) <= 100), 1
    )
    for f in (est.predict_force, est.predict_desired):
        mean, var = f(Xq, Vq)
        assert np.all(np.isfinite(mean[good])) and np.all(np.isfinite(var[good]))
        assert np.all(var[good] >= 0)
        assert np.all(np.isnan(mean[~good]))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"dt": "fast"}, "dt"),
        ({"noise_variance": None}, "noise_variance"),
        ({"force_scale": True}, "force_scale"),
        ({"gp_every": "10"}, "gp_every"),
        ({"n_centres": [5]}, "n_centres"),
    ],
)
def test_non_numbers_are_type_errors_naming_the_parameter(kwargs, name):
    """The shared boundary checks (impenv.estimators._validation): a non-number is an
    InvalidParameterError, which callers catch as TypeError or as ValueError."""
    with pytest.raises(TypeError, match=name):
        IntentionEstimator(**kwargs)
    with pytest.raises(ValueError, match=name):
        IntentionEstimator(**kwargs)


def test_default_gp_rows_are_the_slow_stream_at_its_period():
    """gp_every=None: GP rows every GP_PERIOD of the slow stream (10 at 1 kHz, 5 at 500 Hz),
    every sample without the split (where gp_every does not apply)."""
    assert IntentionEstimator(impedance="identify").gp_every == round(GP_PERIOD / 1e-3) == 10
    assert IntentionEstimator(impedance="identify", dt=2e-3).gp_every == 5
    assert IntentionEstimator(split_excitation=True, dt=0.05).gp_every == 1
    assert IntentionEstimator().gp_every == 1
    assert IntentionEstimator(impedance="identify", gp_every=1).gp_every == 1


def test_integral_floats_are_integers_and_fractions_are_not():
    assert IntentionEstimator(gp_every=10.0).gp_every == 10
    with pytest.raises(ValueError, match="gp_every"):
        IntentionEstimator(gp_every=2.5)


@pytest.mark.parametrize("bad", [np.array(["a", "b"]), [None, 0.0], np.array([True, False])])
def test_non_numeric_samples_raise_before_touching_state(data, bad):
    _t, X, V, A, U, _ = data
    est = IntentionEstimator()
    est.update(X[0], V[0], A[0], U[0])
    before = _state(est)
    with pytest.raises(TypeError, match="u"):
        est.update(X[1], V[1], A[1], bad)
    with pytest.raises(TypeError, match="xdot"):
        est.predict_force(X[:2], [bad, bad])
    assert _state(est) == before
