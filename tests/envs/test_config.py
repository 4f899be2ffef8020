"""The shared configuration validators and action check."""

import numpy as np
import pytest

from impenv.envs.config import (
    check_action,
    merge_config,
    require_choice,
    require_nonnegative,
    require_positive,
    require_range,
)


def test_merge_config_overrides_and_rejects_typos():
    cfg = merge_config({"a": 1, "b": 2}, {"b": 3})
    assert cfg == {"a": 1, "b": 3}
    with pytest.raises(ValueError, match=r"'c'.*allowed keys.*'a', 'b'"):
        merge_config({"a": 1, "b": 2}, {"c": 0})


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf, [1.0, 0.0]])
def test_require_positive_names_parameter(bad):
    with pytest.raises(ValueError, match="physics_dt"):
        require_positive("physics_dt", bad)


def test_validators_accept_valid_values():
    require_positive("x", [1.0, 2.0])
    require_nonnegative("x", 0.0)
    require_choice("human", "impedance", ("impedance", "two_link"))
    require_range("angle", 30.0, -90.0, 90.0)


def test_validators_reject_invalid_values():
    with pytest.raises(ValueError, match="noise"):
        require_nonnegative("noise", -1e-3)
    with pytest.raises(ValueError, match=r"human.*impedance.*two_link"):
        require_choice("human", "robot", ("impedance", "two_link"))
    with pytest.raises(ValueError, match="angle"):
        require_range("angle", 90.0, -90.0, 90.0)


def test_check_action_clips_and_rejects_non_finite():
    np.testing.assert_array_equal(check_action([2.0, -0.5], (2,)), [1.0, -0.5])
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            check_action(bad, (2,))
    with pytest.raises(ValueError, match="shape"):
        check_action([0.0, 0.0, 0.0], (2,))
