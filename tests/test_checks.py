"""The shared scalar checks (impenv._checks): one raising and one passing case each, the bool
pitfall, NaN/inf, and messages naming the parameter, the allowed range and the value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from impenv import _checks as ch

Invalid = ch.InvalidParameterError
NON_FINITE = [math.nan, math.inf, -math.inf, np.float64("nan")]
BOOLS = [True, False, np.bool_(True)]


def test_invalid_parameter_error_is_a_type_and_a_value_error():
    assert issubclass(Invalid, TypeError) and issubclass(Invalid, ValueError)


def test_as_real():
    assert ch.as_real("x", np.int64(3)) == 3.0 and type(ch.as_real("x", np.int64(3))) is float
    for bad in [*BOOLS, "1", None, [1.0], np.array(1.0)]:
        with pytest.raises(Invalid, match=r"^x must be a real number \(> 0\), got"):
            ch.as_real("x", bad, "> 0")


def test_as_real_array():
    assert ch.as_real_array("v", [1, 2], "shape (2,)").dtype.kind == "i"
    for bad in ([True, False], ["a"], [None], [[1.0], [1.0, 2.0]], 1j):
        with pytest.raises(Invalid, match=r"^v must be a real array of shape \(2,\), got"):
            ch.as_real_array("v", bad, "shape (2,)")


def test_check_positive():
    assert ch.check_positive("dt", 1e-300) == 1e-300
    for bad in [0.0, -1.0, *NON_FINITE]:
        with pytest.raises(ValueError, match=r"^dt must be finite and > 0 s, got"):
            ch.check_positive("dt", bad, unit="s")
    for bad in BOOLS:  # True == 1 > 0, but a bool is not a number here
        with pytest.raises(Invalid, match="dt must be a real number"):
            ch.check_positive("dt", bad)


def test_check_nonnegative():
    assert ch.check_nonnegative("lag", 0) == 0.0 and type(ch.check_nonnegative("lag", 0)) is float
    for bad in [-1e-300, *NON_FINITE]:
        with pytest.raises(ValueError, match=r"^lag must be finite and >= 0, got"):
            ch.check_nonnegative("lag", bad)
    with pytest.raises(Invalid):
        ch.check_nonnegative("lag", False)


def test_check_range_message_names_parameter_range_and_value():
    assert ch.check_range("a", -90.0, -90.0, 90.0) == -90.0
    with pytest.raises(ValueError, match=r"^a must be in \(-90, 90\) deg, got 90.0$"):
        ch.check_range("a", 90.0, -90.0, 90.0, unit="deg", low_open=True, high_open=True)
    for bad in NON_FINITE:  # an unbounded range still refuses NaN and inf
        with pytest.raises(ValueError, match=r"^a must be finite, got"):
            ch.check_range("a", bad)
    with pytest.raises(Invalid):
        ch.check_range("a", True, 0.0, 2.0)


def test_check_optional_range():
    assert ch.check_optional_range("stop", None, 1.0) is None
    assert ch.check_optional_range("stop", 2, 1.0, low_open=True) == 2.0
    with pytest.raises(ValueError, match=r"^stop must be None or finite and > 1 s \(start\)"):
        ch.check_optional_range("stop", 1.0, 1.0, unit="s", low_open=True, note="start")


def test_check_array_range():
    out = ch.check_array_range("m", (1, 2), 0.0, 10.0, shapes=((), (2,)), low_open=True)
    assert out.dtype == np.float64 and out.tolist() == [1.0, 2.0]
    assert ch.check_array_range("m", 3.0, 0.0, shapes=((),)).shape == ()
    for bad in [(1.0, 0.0), (1.0, 11.0), *((1.0, v) for v in NON_FINITE)]:
        with pytest.raises(ValueError, match=r"^m must be in \(0, 10\] kg, got"):
            ch.check_array_range("m", bad, 0.0, 10.0, shapes=((2,),), unit="kg", low_open=True)
    with pytest.raises(ValueError, match=r"^m must have shape \(\) or \(2,\), got"):
        ch.check_array_range("m", (1.0, 2.0, 3.0), 0.0, shapes=((), (2,)))
    for bad in [True, (True, True), ("1", "2"), None]:
        with pytest.raises(Invalid, match=r"^m must be a real array of shape \(2,\), entries"):
            ch.check_array_range("m", bad, 0.0, shapes=((2,),))


def test_check_int():
    assert ch.check_int("n", np.int64(3), 1, 6) == 3 and type(ch.check_int("n", 4.0, 1)) is int
    for bad in (0, 7, 2.5, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^n must be an integer in \[1, 6\], got"):
            ch.check_int("n", bad, 1, 6)
    with pytest.raises(ValueError, match=r"^n must be an integer >= 1, got 4.0$"):
        ch.check_int("n", 4.0, 1, allow_float=False)
    for bad in [*BOOLS, "3", None]:  # True == 1 is in [0, 6], but a bool is not an integer
        with pytest.raises(Invalid, match=r"^n must be an integer in \[0, 6\]"):
            ch.check_int("n", bad, 0, 6)


def test_check_choice():
    assert ch.check_choice("mode", None, (None, "human")) is None
    assert ch.check_choice("flag", True, (True, False)) is True
    for bad in ("robot", True, 1.5):  # True == 1 would pass a plain ``in`` for (1, 2)
        with pytest.raises(ValueError, match=r"^mode must be one of \(1, 2\), got"):
            ch.check_choice("mode", bad, (1, 2))


def test_check_interval():
    assert ch.check_interval("band", (2, 15.0), 0.0, 500.0) == (2.0, 15.0)
    assert ch.check_interval("band", (0.05, 1.0), 0.05, 500.0, low_closed=True) == (0.05, 1.0)
    text = r"^band must be a pair \(low, high\) with 0.05 < low < high < 500 Hz, got"
    for bad in [(0.05, 1.0), (2.0, 1.0), (2.0, 500.0), (math.nan, 1.0), (1.0, math.inf)]:
        with pytest.raises(ValueError, match=text):
            ch.check_interval("band", bad, 0.05, 500.0, unit="Hz")
    for bad in ["ab", (1.0,), (True, 2.0), None]:
        with pytest.raises(Invalid, match=r"^band must be a pair"):
            ch.check_interval("band", bad, 0.0, 500.0)
    with pytest.raises(ValueError, match=r"with 0.05 <= low < high"):
        ch.check_interval("band", (0.01, 1.0), 0.05, 500.0, low_closed=True)
