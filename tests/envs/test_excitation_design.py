"""Excitation keys ``period`` (lines midway between a task period's harmonics) and ``spectrum``."""

import numpy as np
import pytest

from impenv.contracts import SensorBatch, concatenate
from impenv.envs.admittance_handle import AdmittanceHandleEnv

PERIOD = 8.0 * np.pi / 2.618  # the paper path's period (s)
BASE = {"kind": "multisine", "rms": 1.0, "band": (2.0, 8.0), "lines": 12}


def _excitation(excitation, seconds, seed=0):
    env = AdmittanceHandleEnv(human="none", path="circle", config={"excitation": excitation})
    _, info = env.reset(seed=seed)
    batches = [SensorBatch.of(info)]
    for _ in range(round(seconds / 0.01)):
        *_, step_info = env.step(np.zeros(2))
        batches.append(SensorBatch.of(step_info))
    return concatenate(batches), info["excitation_lines"]


def test_period_puts_every_line_midway_between_harmonics_inside_its_slot():
    s, lines = _excitation({**BASE, "period": PERIOD}, seconds=2 * PERIOD + 0.1)
    k = lines * PERIOD - 0.5
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)  # f = (k + ½) / period
    slots = np.geomspace(2.0, 8.0, 25)
    idx = np.searchsorted(slots, lines) - 1
    np.testing.assert_array_equal(idx[0], 2 * np.arange(12))
    np.testing.assert_array_equal(idx[1], 2 * np.arange(12) + 1)
    # anti-periodic: e(t + period) = −e(t), so any period-periodic force is orthogonal to it
    n = round(PERIOD / 1e-3)
    e = s.excitation
    shift = n * 1e-3 - PERIOD  # the period is not a whole number of samples: ≤ Σ a ω shift
    np.testing.assert_allclose(
        e[n:] + e[:-n], 0.0, atol=2 * np.pi * 8.0 * np.sqrt(2.0 * 12) * abs(shift) + 1e-9
    )
    np.testing.assert_allclose(np.sqrt(np.mean(e**2, axis=0)), 1.0, rtol=0.03)


def test_period_changes_only_the_frequencies_of_the_same_draws():
    _, free = _excitation(BASE, seconds=0.01)
    _, snapped = _excitation({**BASE, "period": PERIOD}, seconds=0.01)
    # each line moves by at most one grid spacing, inside its slot
    assert np.all(np.abs(snapped - free) <= 1.0 / PERIOD)


def test_falling_spectrum_amplitudes_fall_as_one_over_frequency_at_the_same_rms():
    s, lines = _excitation({**BASE, "spectrum": "falling"}, seconds=30.0)
    e = s.excitation
    np.testing.assert_allclose(np.sqrt(np.mean(e**2, axis=0)), 1.0, rtol=0.03)
    t = s.t
    edges = np.geomspace(2.0, 8.0, 25)
    centre = np.sqrt(edges[:-1] * edges[1:]).reshape(12, 2).T
    for axis in range(2):
        w = 2 * np.pi * lines[axis]
        basis = np.hstack([np.sin(np.outer(t, w)), np.cos(np.outer(t, w))])
        coef, *_ = np.linalg.lstsq(basis, e[:, axis], rcond=None)
        amp = np.hypot(coef[:12], coef[12:])
        np.testing.assert_allclose(amp * centre[axis], (amp * centre[axis])[0], rtol=1e-9)
        np.testing.assert_allclose(np.sum(amp**2), 2.0, rtol=1e-9)  # Σ a² = 2 rms²
        assert amp[0] > 3.0 * amp[-1]


def test_default_keys_reproduce_the_flat_random_layout():
    a, la = _excitation(BASE, seconds=0.5, seed=3)
    b, lb = _excitation({**BASE, "spectrum": "flat", "period": None}, seconds=0.5, seed=3)
    np.testing.assert_array_equal(la, lb)
    np.testing.assert_array_equal(a.excitation, b.excitation)


@pytest.mark.parametrize(
    "exc,field",
    [
        ({"period": 0.0}, "period"),
        ({"period": -2.0}, "period"),
        ({"period": float("nan")}, "period"),
        ({"period": 3.0}, "period"),  # slots at 2 Hz narrower than 1 / 3 s
        ({"spectrum": "pink"}, "spectrum"),
    ],
)
def test_invalid_design_keys_name_the_field(exc, field):
    with pytest.raises(ValueError, match=field):
        AdmittanceHandleEnv(config={"excitation": {**BASE, **exc}})
