"""The env config helpers: key merging, the parameter-table rules and the action check."""

import math

import numpy as np
import pytest

from impenv._checks import InvalidParameterError
from impenv.envs.config import (
    Flag,
    Integer,
    Param,
    Real,
    check_action,
    defaults,
    merge_config,
    validate,
)


def test_merge_config_overrides_and_rejects_typos():
    cfg = merge_config({"a": 1, "b": 2}, {"b": 3})
    assert cfg == {"a": 1, "b": 3}
    with pytest.raises(ValueError, match=r"'c'.*allowed keys.*'a', 'b'"):
        merge_config({"a": 1, "b": 2}, {"c": 0})


TABLE = {
    "dt": Param(1e-3, Real(0.0, 1.0, low_open=True), "s"),
    "mass": Param((2.0, 2.0), Real(0.0, 10.0, low_open=True, shapes=((), (2,))), "kg"),
    "order": Param(4, Integer(1, 8)),
    "flag": Param(True, Flag()),
}


def test_defaults_pass_their_own_rules():
    validate(TABLE, defaults(TABLE))


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("dt", 0.0, r"^dt must be in \(0, 1\], got 0.0$"),
        ("dt", 1.5, r"^dt must be in \(0, 1\], got 1.5$"),
        ("dt", math.nan, r"^dt must be in \(0, 1\], got nan$"),
        ("dt", math.inf, r"^dt must be in \(0, 1\], got inf$"),
        ("mass", (1.0, 0.0), r"^mass must be in \(0, 10\], got \(1.0, 0.0\)$"),
        ("mass", (1.0, 2.0, 3.0), r"^mass must have shape \(\) or \(2,\), got"),
        ("order", 0, r"^order must be an integer in \[1, 8\], got 0$"),
        ("order", 4.0, r"^order must be an integer in \[1, 8\], got 4.0$"),
        ("flag", 1, r"^flag must be True or False, got 1$"),
    ],
)
def test_rules_reject_naming_key_range_and_value(key, value, message):
    with pytest.raises(ValueError, match=message):
        validate(TABLE, {**defaults(TABLE), key: value})


@pytest.mark.parametrize(
    ("key", "value"),
    [("dt", True), ("dt", "0.1"), ("dt", None), ("mass", ("1", "2")), ("order", True)],
)
def test_rules_refuse_non_numbers_and_bools(key, value):
    with pytest.raises(InvalidParameterError, match=f"^{key} must be"):
        validate(TABLE, {**defaults(TABLE), key: value})


def test_rules_accept_boundary_and_per_axis_values():
    validate(TABLE, {**defaults(TABLE), "dt": 1.0, "mass": 10.0, "order": np.int64(8)})
    validate(TABLE, {**defaults(TABLE), "mass": np.array([1e-9, 10.0])})


def test_check_action_clips_and_rejects_non_finite():
    np.testing.assert_array_equal(check_action([2.0, -0.5], (2,)), [1.0, -0.5])
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            check_action(bad, (2,))
    with pytest.raises(ValueError, match="shape"):
        check_action([0.0, 0.0, 0.0], (2,))
