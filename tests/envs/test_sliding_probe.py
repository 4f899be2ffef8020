"""SlidingProbe-v0 / SurfaceForce-v0: API conformance and physics against independent truth."""

from __future__ import annotations

import itertools
import math
import pickle
import warnings
from functools import cache

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import impenv  # noqa: F401  (registers the ids)
from impenv.contracts import ProbeTruth, SensorBatch
from impenv.envs.press_test import press_test
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.envs.surface_force import SurfaceForceEnv
from impenv.envs.surfaces import Surface

IDS = ("impenv/SlidingProbe-v0", "impenv/SurfaceForce-v0")
CASES = [(s, a) for s in ("acrylic", "file", "sponge") for a in (0.0, 30.0)]
MU = {"acrylic": 0.15, "file": 0.45, "sponge": 0.41}
RADIUS = 0.019


# ----------------------------------------------------------------------------- API
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array", "human"])
def test_check_env_without_warnings(env_id: str, render_mode: str | None) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, render_mode=render_mode).unwrapped
        gym_check_env(env)
        sb3_check_env(env, warn=True, skip_render_check=render_mode is None)
        env.close()


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
def test_rgb_array_frame_shows_probe_and_surface(cls: type) -> None:
    env = cls(render_mode="rgb_array", surface="sponge", angle=30.0)
    env.reset(seed=0)
    env.step(np.zeros(2))
    frame = env.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)[::7]}
    assert (235, 210, 90) in colours  # sponge colour
    assert (30, 30, 30) in colours  # probe outline
    env.close()


def _rollout(env: SlidingProbeEnv, actions: np.ndarray, seed: int) -> list:
    obs, info = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, *_, info = env.step(a)
        out += [obs, np.float64(r), SensorBatch.of(info).force_raw, ProbeTruth.of(info).position]
    return out


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
def test_determinism_and_pickle_replay(cls: type) -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 2))
    env = cls()
    first = _rollout(env, actions, seed=7)
    clone = pickle.loads(pickle.dumps(env))  # mid-episode pickle: rebuilt from ctor args
    for a, b in zip(first, _rollout(clone, actions, seed=7), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(first, _rollout(env, actions, seed=7), strict=True):  # space rebuilt
        np.testing.assert_array_equal(a, b)
    other = _rollout(env, actions, seed=8)
    assert not np.array_equal(first[3], other[3])  # noise differs with the seed


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
def test_actions_validated_and_clipped(cls: type) -> None:
    env = cls()
    env.reset(seed=1)
    for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    big = _rollout(env, np.array([[5.0, -3.0]] * 5), seed=2)
    unit = _rollout(env, np.array([[1.0, -1.0]] * 5), seed=2)
    for a, b in zip(big, unit, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"surface": "glass"}, "surface"),
        ({"surface": 1.5}, "surface"),
        ({"angle": 90.0}, "angle"),
        ({"angle": -90.0}, "angle"),
        ({"angle": 135.0}, "angle"),
        ({"angle": math.nan}, "angle"),
        ({"config": {"physics_dt": 0.0}}, "physics_dt"),
        ({"config": {"physics_dt": 2e-3}}, "physics_dt"),
        ({"config": {"sensor_dt": -2e-3}}, "sensor_dt"),
        ({"config": {"agent_dt": 0.0}}, "agent_dt"),
        ({"config": {"agent_dt": 0.011}}, "agent_dt"),
        ({"config": {"p_gain": 0.0}}, "p_gain"),
        ({"config": {"d_gain": -1.0}}, "d_gain"),
        ({"config": {"probe_mass": -0.1}}, "probe_mass"),
        ({"config": {"filter_cutoff": 0.0}}, "filter_cutoff"),
        ({"config": {"filter_cutoff": 300.0}}, "filter_cutoff"),
        ({"config": {"ripple_cutoff": -20.0}}, "ripple_cutoff"),
        ({"config": {"force_noise_std": -0.1}}, "force_noise_std"),
        ({"config": {"rigid_contact_stiffness": 0.0}}, "rigid_contact_stiffness"),
        ({"config": {"filter_order": 0}}, "filter_order"),
        ({"config": {"filter_order": -2}}, "filter_order"),
        ({"config": {"filter_order": 2.5}}, "filter_order"),
        ({"config": {"filter_order": "4"}}, "filter_order"),
        ({"config": {"filter_order": True}}, "filter_order"),
        ({"config": {"no_such_key": 1}}, "no_such_key"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_invalid_configuration_raises_naming_parameter(cls: type, kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        cls(**kwargs)


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
def test_reset_rejects_unknown_options(cls: type) -> None:
    env = cls()
    with pytest.raises(ValueError, match="human_params"):
        env.reset(seed=0, options={"human_params": {}})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"seed": 3})
    env.reset(seed=0, options={})  # empty options are fine
    env.reset(seed=0, options=None)


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
def test_filter_order_is_used(cls: type) -> None:
    env = cls(config={"filter_order": 2})
    env.reset(seed=0)
    assert env._sensors.filter.sos.shape == (1, 6)  # one second-order section


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
def test_render_before_reset_raises(cls: type) -> None:
    env = cls(render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.reset(seed=0)
    assert env.render().shape == (500, 500, 3)
    env.close()


def test_info_stiffness_is_series_of_contact_and_finger() -> None:
    env = SlidingProbeEnv(surface="acrylic")
    _, info = env.reset(seed=0)
    k, f = 5e4, 700.0  # default rigid penalty contact, soft finger
    assert info["stiffness"] == pytest.approx(k * f / (k + f), rel=1e-12)
    assert info["stiffness"] == pytest.approx(690.335, abs=1e-3)
    _, info = SlidingProbeEnv(surface="sponge").reset(seed=0)
    assert info["stiffness"] == pytest.approx(260.0 * 700.0 / 960.0, rel=1e-12)


def test_surface_force_specific_validation() -> None:
    with pytest.raises(ValueError, match="force_setpoint"):
        SurfaceForceEnv(config={"force_setpoint": 0.0})
    with pytest.raises(ValueError, match="materials"):
        SurfaceForceEnv(config={"materials": ("acrylic", "glass")})
    with pytest.raises(ValueError, match="angle_range"):
        SurfaceForceEnv(config={"angle_range": (-95.0, 10.0)})
    with pytest.raises(ValueError, match="path_radius"):
        SlidingProbeEnv(surface="sponge", config={"path_radius": 0.01})


# ----------------------------------------------------------------------------- physics
@pytest.mark.parametrize("angle", [0.0, 30.0, -45.0])
def test_stroke_is_a_semicircle_whose_velocity_is_its_derivative(angle: float) -> None:
    """The scripted target: -R t during the first hold, -R n at mid-stroke, +R t after the
    stroke (at rest), on the circle of radius R throughout; the velocity equals the central
    difference of the position."""
    from impenv.envs.placement import surface_frame
    from impenv.envs.probe_stroke import stroke_outline, stroke_target

    c = SlidingProbeEnv.default_config()
    t_vec, n_vec = surface_frame(angle)
    radius, hold, stroke = c["path_radius"], c["hold_duration"], c["stroke_duration"]

    def at(t: float) -> np.ndarray:
        return np.array(stroke_target(c, t_vec, n_vec, t))

    np.testing.assert_allclose(at(0.5 * hold), [*(-radius * t_vec), 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(at(hold + 0.5 * stroke)[:2], -radius * n_vec, atol=1e-15)
    np.testing.assert_allclose(at(2 * hold + stroke), [*(radius * t_vec), 0.0, 0.0], atol=1e-15)
    h = 1e-6
    for t in np.linspace(hold + 0.01, hold + stroke - 0.01, 17):
        fd = (at(t + h)[:2] - at(t - h)[:2]) / (2 * h)
        np.testing.assert_allclose(at(t)[2:], fd, rtol=1e-6, atol=1e-9)
    pts = stroke_outline(c, t_vec, n_vec)
    assert pts.shape == (80, 2)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), radius, rtol=1e-12)
    assert np.all(pts @ n_vec <= 1e-15)  # the lower half: never above the centre


@cache
def _episode(surface: str, angle: float) -> dict[str, np.ndarray | list]:
    """One full zero-action SlidingProbe episode, sample arrays concatenated."""
    env = SlidingProbeEnv(surface=surface, angle=angle)
    c = env.config
    _, info0 = env.reset(seed=11)
    keys = ("t", "position", "force", "pos_true", "vel_true", "force_true", "gap")
    rec: dict = {k: [] for k in keys}
    events, step_info = [], []
    for _ in range(round((c["stroke_duration"] + 2 * c["hold_duration"]) / c["agent_dt"])):
        _, _, term, trunc, info = env.step(np.zeros(2))
        assert not term and not trunc
        s, tr = SensorBatch.of(info), ProbeTruth.of(info)
        for k, v in (
            ("t", s.t),
            ("position", s.position),
            ("force", s.force),
            ("pos_true", tr.position),
            ("vel_true", tr.velocity),
            ("force_true", tr.force),
            ("gap", tr.gap),
        ):
            rec[k].append(v)
        events += info["events"]
        step_info.append(
            (info["contact_event"], info["separation_event"], info["events"], info["in_contact"])
        )
    out = {k: np.concatenate(v) for k, v in rec.items()}
    out.update(
        events=events,
        steps=step_info,
        n=info0["surface_normal"],
        tan=info0["surface_tangent"],
        q=info0["surface_point"],
    )
    return out


def _geometric_gap(ep: dict) -> np.ndarray:
    """Independent gap from the true positions and the surface geometry."""
    return (ep["pos_true"] - ep["q"]) @ ep["n"] - RADIUS


def test_surface_geometry_matches_angle() -> None:
    ep = _episode("acrylic", 30.0)
    a = math.radians(30.0)
    np.testing.assert_allclose(ep["n"], [-math.sin(a), math.cos(a)], atol=1e-12)
    np.testing.assert_allclose(ep["tan"] @ ep["n"], 0.0, atol=1e-12)


@pytest.mark.parametrize(("surface", "angle"), CASES)
def test_peak_force_and_episode_phases(surface: str, angle: float) -> None:
    ep = _episode(surface, angle)
    peak = np.max(np.linalg.norm(ep["force_true"], axis=1))
    assert peak == pytest.approx(1.8, abs=0.3)
    # the measured (filtered) force sees the same peak
    assert np.max(np.linalg.norm(ep["force"], axis=1)) == pytest.approx(1.8, abs=0.3)
    gap = _geometric_gap(ep)
    inside = np.where(gap < 0)[0]
    assert gap[0] > 0.01 and gap[-1] > 0.01  # free space at both ends
    t_in = ep["t"][inside[-1]] - ep["t"][inside[0]]
    assert 0.8 < t_in < 2.0  # ~1-2 s of contact, as in the paper's Fig. 7
    slide = (ep["pos_true"][inside[-1]] - ep["pos_true"][inside[0]]) @ ep["tan"]
    assert 0.03 < slide < 0.1  # a few cm of sliding, in +t
    speed = ep["vel_true"][inside] @ ep["tan"]
    assert 0.02 < np.median(speed) < 0.1


@pytest.mark.parametrize(("surface", "angle"), CASES)
def test_sliding_friction_ratio(surface: str, angle: float) -> None:
    ep = _episode(surface, angle)
    n, tan, mu = ep["n"], ep["tan"], MU[surface]
    f_n = -ep["force_true"] @ n  # force by probe on surface: pressing gives n·f < 0
    f_t = ep["force_true"] @ tan
    v_t = ep["vel_true"] @ tan
    sliding = (f_n > 0.2) & (np.abs(v_t) > 1e-3)
    assert sliding.sum() > 300
    np.testing.assert_allclose(np.abs(f_t[sliding]) / f_n[sliding], mu, atol=0.02)
    # the friction on the surface points along the sliding direction
    assert np.all(np.sign(f_t[sliding]) == np.sign(v_t[sliding]))
    # through the sensor chain (noise + same Butterworth on both axes)
    fm_n, fm_t = -ep["force"] @ n, ep["force"] @ tan
    t, inside = ep["t"], np.where(_geometric_gap(ep) < 0)[0]
    window = (t > t[inside[0]] + 0.1) & (t < t[inside[-1]] - 0.1) & (fm_n > 0.3)
    assert np.sum(np.abs(fm_t[window])) / np.sum(fm_n[window]) == pytest.approx(mu, abs=0.02)


@pytest.mark.parametrize(("surface", "angle"), [("acrylic", 0.0), ("sponge", 30.0)])
def test_events_match_geometry(surface: str, angle: float) -> None:
    ep = _episode(surface, angle)
    gap, t, events = _geometric_gap(ep), ep["t"], ep["events"]
    np.testing.assert_allclose(gap, ep["gap"], atol=1e-12)
    kinds = [k for _, k in events]
    assert kinds[0] == "contact" and kinds[-1] == "separation"
    assert all(a != b for a, b in itertools.pairwise(kinds))  # alternate
    times = np.array([e for e, _ in events])
    assert np.all(np.diff(times) > 0)
    # every sign change of the sampled gap has an odd number of events in its interval
    inside = gap < 0
    prev = np.concatenate([[False], inside[:-1]])
    t_prev = np.concatenate([[0.0], t[:-1]])
    for k in range(len(t)):
        count = np.sum((times > t_prev[k]) & (times <= t[k]))
        assert count % 2 == int(inside[k] != prev[k])
    # main contact / separation times agree with the linearly interpolated sampled gap
    first_in, last_in = np.argmax(inside), len(inside) - 1 - np.argmax(inside[::-1])
    t_c = t[first_in - 1] + (t[first_in] - t[first_in - 1]) * gap[first_in - 1] / (
        gap[first_in - 1] - gap[first_in]
    )
    t_s = t[last_in] + (t[last_in + 1] - t[last_in]) * gap[last_in] / (
        gap[last_in] - gap[last_in + 1]
    )
    assert times[0] == pytest.approx(t_c, abs=2e-4)
    assert times[-1] == pytest.approx(t_s, abs=2e-4)
    # per-step flags agree with the event list and the end-of-step gap
    for step, (c_ev, s_ev, evs, in_contact) in enumerate(ep["steps"]):
        assert c_ev == any(k == "contact" for _, k in evs)
        assert s_ev == any(k == "separation" for _, k in evs)
        assert in_contact == bool(gap[5 * step + 4] < 0)


def test_sensor_contract() -> None:
    env = SlidingProbeEnv()
    obs, info = env.reset(seed=0)
    s = SensorBatch.of(info)
    assert s.t.shape == (1,) and s.t[0] == 0.0
    for key in ("position", "force", "position_raw", "force_raw"):
        assert getattr(s, key).shape == (1, 2) and getattr(s, key).dtype == np.float64
    obs, _, _, _, info = env.step(np.zeros(2))
    s = SensorBatch.of(info)
    np.testing.assert_allclose(s.t, [0.002, 0.004, 0.006, 0.008, 0.010])
    assert s.position.shape == (5, 2) and s.force_raw.shape == (5, 2)
    # encoder quantisation of 1e-5 m
    q = s.position_raw / 1e-5
    np.testing.assert_allclose(q, np.round(q), atol=1e-6)
    np.testing.assert_allclose(obs[:2], s.position[-1], atol=1e-6)
    np.testing.assert_allclose(obs[4:6], s.force[-1], atol=1e-6)
    # series stiffness of the simulated 5e4 N/m contact and the 700 N/m soft finger (closed form)
    assert info["stiffness"] == pytest.approx(5e4 * 700 / (5e4 + 700))
    assert math.isinf(info["surface_stiffness"])
    assert SlidingProbeEnv(surface="sponge").reset(seed=0)[1]["stiffness"] == pytest.approx(
        260 * 700 / 960
    )


def _press(surface: str | Surface, angle: float, depth: float, **cfg) -> tuple[float, float]:
    """Static normal force (N) and penetration (m) with the target ``depth`` below the surface."""
    return press_test(surface, angle, depth, config=cfg or None)


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_static_press_sponge_stiffness(angle: float) -> None:
    f1, d1 = _press("sponge", angle, 0.006)
    f2, d2 = _press("sponge", angle, 0.012)
    assert f1 / d1 == pytest.approx(260.0, rel=0.05)
    assert f2 / d2 == pytest.approx(260.0, rel=0.05)
    assert (f2 - f1) / (d2 - d1) == pytest.approx(260.0, rel=0.05)
    # series with the PD spring: f = (P k / (P + k)) * target depth
    assert f2 == pytest.approx(200 * 260 / 460 * 0.012, rel=0.05)
    custom = Surface(friction=0.3, stiffness=800.0, name="rubber")
    f3, d3 = _press(custom, angle, 0.012)
    assert f3 / d3 == pytest.approx(800.0, rel=0.05)


@pytest.mark.parametrize(("surface", "angle"), [(s, a) for s, a in CASES if s != "sponge"])
def test_rigid_penetration_under_half_mm_at_1_8_newton(surface: str, angle: float) -> None:
    f_n, pen = _press(surface, angle, 1.8 / 200.0)
    assert f_n == pytest.approx(1.8, abs=0.1)
    assert 0.0 <= pen < 0.5e-3


def test_gravity_without_compensation_keeps_peak_force() -> None:
    env = SlidingProbeEnv(surface="file", angle=30.0, config={"gravity_compensation": False})
    env.reset(seed=0)
    peak = 0.0
    for _ in range(500):
        *_, info = env.step(np.zeros(2))
        peak = max(peak, float(np.max(np.linalg.norm(ProbeTruth.of(info).force, axis=1))))
    assert peak == pytest.approx(1.8, abs=0.3)


# ----------------------------------------------------------------------------- SurfaceForce
def test_surface_force_draws_hidden_surface_per_episode() -> None:
    env = SurfaceForceEnv()
    seen, angles = set(), []
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        seen.add(info["material"])
        angles.append(info["angle"])
        a = math.radians(info["angle"])
        np.testing.assert_allclose(info["surface_normal"], [-math.sin(a), math.cos(a)])
        assert -30.0 <= info["angle"] <= 30.0
        assert info["gap"] == pytest.approx(0.003, abs=1e-9)  # starts near the surface
        assert obs.shape == (8,)
    assert seen == {"acrylic", "file", "sponge"} and np.std(angles) > 5.0
    assert env.reset(seed=3)[1]["angle"] == env.reset(seed=3)[1]["angle"]


def test_surface_force_reward_terms_and_regulation() -> None:
    """A scripted force controller using the hidden normal earns more than doing nothing."""

    def run(controlled: bool) -> float:
        env = SurfaceForceEnv(surface="sponge", angle=20.0)
        _, info = env.reset(seed=4)
        n, t = info["surface_normal"], info["surface_tangent"]
        total, f_meas = 0.0, np.zeros(2)
        for _ in range(300):
            a = np.zeros(2)
            if controlled:
                err = 1.0 - float(-f_meas @ n)
                a = np.clip(-0.5 * err * n + 0.2 * t, -1, 1)
            obs, r, *_, info = env.step(a)
            f_meas = obs[4:6].astype(float)
            assert r == pytest.approx(sum(info["reward_terms"].values()))
            assert set(info["reward_terms"]) == {"force", "speed", "action"}
            total += r
        if controlled:
            assert float(-info["force_true"] @ n) == pytest.approx(1.0, abs=0.3)
        return total

    assert run(True) > run(False) + 50.0
