"""The estimators' boundary checks: canonical values, and messages naming parameter and range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from impenv import _checks
from impenv.estimators import _validation as val
from impenv.estimators.identification import HandImpedanceIdentifier
from impenv.estimators.perception import DetectorConfig, ImpedancePerception

Invalid = val.InvalidParameterError
NOT_NUMBERS = ["1.0", None, True, np.bool_(True), [1.0], object()]


@pytest.mark.parametrize("name", sorted(set(_checks.__all__) & set(val.__all__)))
def test_scalar_checks_are_the_shared_ones(name):
    """One implementation: the estimators' scalar checks are impenv._checks' own objects."""
    assert getattr(val, name) is getattr(_checks, name)


def test_every_shared_scalar_check_is_re_exported():
    # the shared module's array helpers serve as building blocks and need no re-export
    assert set(_checks.__all__) - set(val.__all__) == {"as_real_array", "check_array_range"}


def test_invalid_parameter_error_is_both_a_type_and_a_value_error():
    assert issubclass(val.InvalidParameterError, TypeError)
    assert issubclass(val.InvalidParameterError, ValueError)


@pytest.mark.parametrize("value", [3, 2.5, np.float32(0.25), np.int64(7), np.float64(-1.0)])
def test_as_real_returns_a_python_float(value):
    out = val.as_real("x", value)
    assert type(out) is float and out == float(value)


@pytest.mark.parametrize("value", NOT_NUMBERS)
def test_as_real_refuses_non_numbers_naming_the_parameter_and_range(value):
    with pytest.raises(
        val.InvalidParameterError, match=r"^gain must be a real number \(> 1\), got"
    ):
        val.as_real("gain", value, "> 1")


def test_check_positive_and_nonnegative():
    assert val.check_positive("dt", 1e-3) == 1e-3
    assert val.check_nonnegative("lag", 0) == 0.0 and type(val.check_nonnegative("lag", 0)) is float
    for bad in (0.0, -1.0, math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match=r"^dt must be finite and > 0 s, got"):
            val.check_positive("dt", bad, unit="s")
    for bad in (-1e-300, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^lag must be finite and >= 0, got"):
            val.check_nonnegative("lag", bad)
    for bad in NOT_NUMBERS:
        with pytest.raises(Invalid, match=r"dt must be a real number \(finite"):
            val.check_positive("dt", bad)


@pytest.mark.parametrize(
    ("low_open", "high_open", "text"),
    [(False, False, r"\[0, 1\]"), (True, False, r"\(0, 1\]"), (False, True, r"\[0, 1\)")],
)
def test_check_range_ends_open_or_closed(low_open, high_open, text):
    kw = {"low_open": low_open, "high_open": high_open, "unit": "m"}
    assert val.check_range("r", 0.5, 0.0, 1.0, **kw) == 0.5
    for end, is_open in ((0.0, low_open), (1.0, high_open)):
        if is_open:
            with pytest.raises(ValueError, match=rf"^r must be in {text} m, got {end!r}$"):
                val.check_range("r", end, 0.0, 1.0, **kw)
        else:
            assert val.check_range("r", end, 0.0, 1.0, **kw) == end
    for bad in (-1e-12, 1.0 + 1e-12, math.nan):
        with pytest.raises(ValueError, match=rf"r must be in {text} m"):
            val.check_range("r", bad, 0.0, 1.0, **kw)


def test_check_range_one_sided_bounds_and_note():
    assert val.check_range("t", 1e300, 2.0) == 1e300
    with pytest.raises(ValueError, match=r"^t must be finite and >= 2 s \(4 block_time\), got inf"):
        val.check_range("t", math.inf, 2.0, unit="s", note="4 block_time")
    with pytest.raises(ValueError, match=r"^t must be finite and < 3, got 3"):
        val.check_range("t", 3, high=3.0, high_open=True)
    with pytest.raises(ValueError, match=r"^t must be finite, got nan"):
        val.check_range("t", math.nan)


def test_check_optional_range():
    assert val.check_optional_range("period", None, 2.0, 120.0) is None
    assert val.check_optional_range("period", 3, 2.0, 120.0) == 3.0
    with pytest.raises(ValueError, match=r"^period must be None or in \[2, 120\] s, got 1"):
        val.check_optional_range("period", 1, 2.0, 120.0, unit="s")
    with pytest.raises(Invalid, match=r"period must be a real number \(None or"):
        val.check_optional_range("period", "3", 2.0, 120.0)


def test_check_int():
    assert val.check_int("n", 3, 1, 6) == 3 and type(val.check_int("n", np.int64(3), 1)) is int
    assert val.check_int("n", 4.0, 1, 6) == 4  # an integral float is an integer
    for bad in (0, 7, 2.5, math.inf, math.nan, -1):
        with pytest.raises(ValueError, match=r"^n must be an integer in \[1, 6\], got"):
            val.check_int("n", bad, 1, 6)
    with pytest.raises(ValueError, match=r"^n must be an integer >= 2, got 1"):
        val.check_int("n", 1, 2)
    assert val.check_int("n", 10**12, 2) == 10**12
    for bad in (True, False, "3", None, [3]):
        with pytest.raises(Invalid, match=r"^n must be an integer in \[0, 6\]"):
            val.check_int("n", bad, 0, 6)


def test_check_choice():
    assert val.check_choice("dim", 2, (2, 3)) == 2
    assert val.check_choice("flag", True, (True, False)) is True
    for bad in (4, "2", True, None):  # True == 1 would pass a plain ``in`` for (1, 2)
        with pytest.raises(ValueError, match=r"^dim must be one of \(1, 2\), got"):
            val.check_choice("dim", bad, (1, 2))


def test_check_interval():
    out = val.check_interval("band", (2, np.float64(15.0)), 0.0, 500.0, unit="Hz")
    assert out == (2.0, 15.0) and all(type(v) is float for v in out)
    text = r"band must be a pair \(low, high\) with 0 < low < high < 500 Hz \(Nyquist\), got"
    for bad in ((0.0, 10.0), (10.0, 5.0), (5.0, 5.0), (2.0, 500.0), (math.nan, 3.0)):
        with pytest.raises(ValueError, match=f"^{text}"):
            val.check_interval("band", bad, 0.0, 500.0, unit="Hz", note="Nyquist")
    for bad in ("wide", "ab", (1.0,), (1.0, 2.0, 3.0), ("1", "2"), 3.0, None):
        with pytest.raises(Invalid, match=f"^{text}"):
            val.check_interval("band", bad, 0.0, 500.0, unit="Hz", note="Nyquist")
    assert val.check_interval("w", (-1e9, 1e9), -math.inf, math.inf) == (-1e9, 1e9)
    with pytest.raises(ValueError, match=r"^w must be a pair \(low, high\) with low < high, got"):
        val.check_interval("w", (1.0, -math.inf), -math.inf, math.inf)


def test_as_vector():
    v = np.array([1.0, 2.0])
    assert val.as_vector("x", v, 2) is v  # the common case is not copied
    out = val.as_vector("x", [1, 2], 2)
    assert out.dtype == np.float64 and out.tolist() == [1.0, 2.0]
    assert val.as_vector("x", np.float32([1, 2]), 2).dtype == np.float64
    np.testing.assert_array_equal(val.as_vector("x", [[1.0, 2.0]], 2, allow_row=True), [1.0, 2.0])
    for bad in (np.zeros(3), np.zeros((1, 2)), np.zeros((2, 1)), 0.5, np.zeros(0)):
        with pytest.raises(ValueError, match=r"^x must have shape \(2,\), got"):
            val.as_vector("x", bad, 2)
    for bad in (["a", "b"], [True, False], [None, 1.0], [1j, 2.0], [[1.0], [1.0, 2.0]]):
        with pytest.raises(
            val.InvalidParameterError, match=r"^x must be a real array of shape \(2,\)"
        ):
            val.as_vector("x", bad, 2)


def test_as_batch():
    out = val.as_batch("u", [[1, 2], [3, 4], [5, 6]], 2, 3)
    assert out.shape == (3, 2) and out.dtype == np.float64
    assert val.as_batch("u", np.zeros((0, 2)), 2).shape == (0, 2)
    for bad in (np.zeros((3, 3)), np.zeros((4, 2)), np.zeros(2), np.zeros((3, 2, 1))):
        with pytest.raises(ValueError, match=r"^u must have shape \(3, 2\), got"):
            val.as_batch("u", bad, 2, 3)
    assert val.as_batch("u", [1.0, 2.0], 2, allow_single=True).shape == (1, 2)
    with pytest.raises(ValueError, match=r"^u must have shape \(n, 2\) or \(2,\), got \(3,\)"):
        val.as_batch("u", np.zeros(3), 2, allow_single=True)
    assert val.as_batch("t", [0.0, 1.0], None, 2).shape == (2,)
    assert val.as_batch("t", 5.0, None, allow_single=True).tolist() == [5.0]
    with pytest.raises(ValueError, match=r"^t must have shape \(n,\), got \(\)"):
        val.as_batch("t", 5.0, None)
    with pytest.raises(
        val.InvalidParameterError, match=r"^u must be a real array of shape \(n, 2\)"
    ):
        val.as_batch("u", [["a", "b"]], 2)


def test_check_matrix():
    np.testing.assert_array_equal(val.check_matrix("k", 3, 2), [[3.0, 0.0], [0.0, 3.0]])
    np.testing.assert_array_equal(val.check_matrix("k", [1, 2], 2), [[1.0, 0.0], [0.0, 2.0]])
    m = np.array([[2.0, -0.5], [-0.5 + 1e-12, 1.0]])
    out = val.check_matrix("k", m, 2)
    np.testing.assert_array_equal(out, out.T)
    assert out[0, 1] == 0.5 * (m[0, 1] + m[1, 0])
    np.testing.assert_array_equal(
        val.check_matrix("k", 0.0, 2, diagonal="nonnegative"), np.zeros((2, 2))
    )
    text = r"^prior mass must be a finite number > 0, 2 such values or a symmetric \(2, 2\) matrix"
    for bad in (
        0.0,
        -1.0,
        [1.0, 0.0],
        [[1.0, 0.5], [0.4, 1.0]],
        [1.0, 2.0, 3.0],
        np.eye(3),
        math.inf,
    ):
        with pytest.raises(ValueError, match=text):
            val.check_matrix("prior mass", bad, 2)
    with pytest.raises(ValueError, match=r"finite number >= 0, .* non-negative diagonal"):
        val.check_matrix("mu_k", -1.0, 2, diagonal="nonnegative")
    with pytest.raises(Invalid, match="prior mass"):
        val.check_matrix("prior mass", "stiff", 2)


def test_check_limits():
    out = val.check_limits("limits", (1, 2.0), ("x", "u"))
    assert out.dtype == np.float64 and out.tolist() == [1.0, 2.0]
    text = r"^limits must be 2 finite numbers > 0 \(x, u\), got"
    for bad in ((1.0,), (1.0, 0.0), (1.0, math.inf), (1.0, math.nan), np.ones((2, 1))):
        with pytest.raises(ValueError, match=text):
            val.check_limits("limits", bad, ("x", "u"))
    with pytest.raises(Invalid, match=text):
        val.check_limits("limits", ("a", "b"), ("x", "u"))


def test_within_limits_fails_non_finite_and_beyond_limit_entries():
    v = np.array([[1.0, 10.0], [1.0, 10.0 + 1e-9], [np.nan, 0.0], [0.0, -np.inf], [-1.0, -10.0]])
    np.testing.assert_array_equal(val.within_limits(v, np.array([1.0, 10.0])), [1, 0, 0, 0, 1])
    np.testing.assert_array_equal(val.within_limits(v, 10.0), [1, 0, 0, 0, 1])
    np.testing.assert_array_equal(val.within_limits(np.array([0.5, 2.0, np.nan]), 1.0), [1, 0, 0])
    assert val.within_limits(np.zeros((0, 2)), 1.0).shape == (0,)


@pytest.mark.parametrize(
    "build",
    [
        lambda: HandImpedanceIdentifier(dt="0.001"),
        lambda: HandImpedanceIdentifier(min_blocks=True),
        lambda: HandImpedanceIdentifier(band=("2", "15")),
        lambda: ImpedancePerception(2, "0.002"),
        lambda: ImpedancePerception(2, 2e-3, grid="180"),
        lambda: DetectorConfig(drift=None),
    ],
)
def test_estimators_refuse_non_numbers_as_type_and_value_errors(build):
    with pytest.raises(TypeError):
        build()
    with pytest.raises(ValueError):
        build()
