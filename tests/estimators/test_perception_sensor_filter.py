"""SensorFilter statistics against the closed forms of a first-order digital Butterworth."""

from __future__ import annotations

import pytest
from scipy import signal

from impenv.estimators.perception.sensor_filter import SensorFilter


@pytest.mark.parametrize(("cutoff", "dt"), [(50.0, 2e-3), (5.0, 1e-3), (100.0, 1e-3)])
def test_first_order_matches_closed_forms(cutoff: float, dt: float) -> None:
    """H(z) = b0 (1 + z⁻¹) / (1 − a z⁻¹) with unit DC gain: h_0 = b0, h_k = b0 (1 + a) a^(k−1),
    so (Σh)² / Σh² = 2 / (1 − a), Σ k h_k / Σ h_k = (1 + a) / (2 (1 − a)) samples, h > 0."""
    _, a_coef = signal.butter(1, cutoff, fs=1.0 / dt)
    a = -a_coef[1]  # the pole
    f = SensorFilter.design(cutoff, 1, dt)
    assert f.cutoff == cutoff
    assert f.correlation == pytest.approx(2.0 / (1.0 - a), rel=1e-9)
    assert f.delay == pytest.approx((1.0 + a) / (2.0 * (1.0 - a)) * dt, rel=1e-9)
    assert f.ring == 0.0


def test_fourth_order_delay_is_the_dc_group_delay_and_it_rings() -> None:
    dt = 2e-3
    f = SensorFilter.design(50.0, 4, dt)
    b, a = signal.butter(4, 50.0, fs=1.0 / dt)
    _, gd = signal.group_delay((b, a), w=[1e-6], fs=1.0 / dt)
    assert f.delay == pytest.approx(gd[0] * dt, rel=1e-6)
    assert 0.0 < f.ring < 1.0 and f.correlation > 1.0


def test_unfiltered_data_have_neutral_statistics() -> None:
    assert SensorFilter.design(None, 999, 1e-3) == SensorFilter(None, 1.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("cutoff", "order", "match"),
    [
        (1e-3, 4, r"filter_cutoff must be in \[0.1, 500\) Hz"),
        (500.0, 4, r"filter_cutoff must be in \[0.1, 500\) Hz"),
        (50.0, 17, r"filter_order must be an integer in \[1, 16\]"),
    ],
)
def test_bounds_name_the_parameter_and_range(cutoff: float, order: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SensorFilter.design(cutoff, order, 1e-3)
