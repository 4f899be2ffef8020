"""Metrics against closed forms on synthetic trajectories."""

import math

import numpy as np
import pytest

from agents import metrics as M


def circle(n=2001, radius=0.04, omega=2.0, dt=1e-3):
    t = dt * np.arange(n)
    pos = radius * np.stack([np.cos(omega * t), np.sin(omega * t)], axis=1)
    vel = radius * omega * np.stack([-np.sin(omega * t), np.cos(omega * t)], axis=1)
    acc = -(omega**2) * pos
    return t, pos, vel, acc


def test_effort_power_deviation_closed_forms():
    t, pos, vel, _ = circle()
    force = np.tile([3.0, 4.0], (len(t), 1))  # |f| = 5 N
    assert M.human_effort(force) == pytest.approx(5.0)
    # |f . v| for f = 5 N at angle phi against a speed r*omega: mean |cos| = 2/pi
    r_omega = 0.04 * 2.0
    expected = 5.0 * r_omega * np.mean(np.abs(np.cos(2.0 * t - math.atan2(4, 3) - math.pi / 2)))
    assert M.human_power(force, vel) == pytest.approx(expected, rel=1e-9)
    shifted = pos + np.array([0.003, -0.004])
    assert M.deviation(pos, shifted) == pytest.approx(0.005)


def test_work_of_constant_force_is_force_times_displacement():
    t, pos, vel, _ = circle(n=20001, dt=1e-4)
    force = np.tile([2.0, -1.0], (len(t), 1))
    dt = M.sample_durations(t)
    expected = float(np.array([2.0, -1.0]) @ (pos[-1] - pos[0]))
    assert M.work(force, vel, dt) == pytest.approx(expected, abs=2e-5)


def test_jerk_of_uniform_circular_motion():
    t, _, _, acc = circle(n=5001, omega=3.0, dt=1e-4)
    # |d^3x/dt^3| = r omega^3 on a circle
    assert M.rms_jerk(acc, t) == pytest.approx(0.04 * 27.0, rel=1e-3)
    assert M.rms_jerk(acc[:1], t[:1]) == 0.0


def test_handle_metrics_keys_and_return():
    t, pos, vel, acc = circle(n=101)
    out = M.handle_metrics(t, pos, vel, acc, np.ones_like(pos), pos, np.zeros_like(pos), -3.5)
    assert list(out) == list(M.HANDLE_METRICS)
    assert out["deviation"] == 0.0 and out["assistive_work"] == 0.0 and out["return"] == -3.5


def test_surface_metrics_score_only_contact_after_settle():
    t = 0.01 * np.arange(1, 301)
    contact = t >= 1.0
    fn = np.where(contact, 1.2, 0.0)
    fn[(t >= 1.0) & (t < 1.5)] = 5.0  # impact transient, excluded by the settle time
    vt = np.full_like(t, 0.03)
    out = M.surface_metrics(t, fn, vt, contact, 1.0, 0.02, -1.0, settle_time=0.5)
    assert out["normal_force_rms_error"] == pytest.approx(0.2)
    assert out["speed_error"] == pytest.approx(0.01)
    assert out["contact_fraction"] == pytest.approx(np.mean(contact))
    no_settle = M.surface_metrics(t, fn, vt, contact, 1.0, 0.02, -1.0)
    assert no_settle["normal_force_rms_error"] > 1.0
    never = M.surface_metrics(t, fn, vt, np.zeros_like(contact), 1.0, 0.02, 0.0)
    assert math.isnan(never["normal_force_rms_error"]) and never["contact_fraction"] == 0.0


def test_summarize_mean_std_ignores_nan():
    recs = [{"a": 1.0, "b": float("nan")}, {"a": 3.0, "b": 2.0}]
    s = M.summarize(recs)
    assert s["a"] == {"mean": 2.0, "std": 1.0, "n": 2}
    assert s["b"]["mean"] == 2.0 and s["b"]["n"] == 1
    assert M.summarize([]) == {}
    assert M.relative_reduction(0.6, 1.0) == pytest.approx(0.4)
