"""AdmittanceHandle excitation: admittance identity, RMS, spectrum, window, validation, matrices."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import impenv  # noqa: F401  (registers the envs)
from impenv.contracts import HandleTruth, SensorBatch, concatenate
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.humans import ARM_LENGTHS

MULTISINE = {"kind": "multisine", "rms": 1.0, "band": (2.0, 15.0), "lines": 12}
NOISE = {"kind": "noise", "rms": 1.5, "band": (3.0, 20.0)}


def _run(env, steps, seed=0, action=None, options=None):
    _, info = env.reset(seed=seed, options=options)
    batches, truths, infos = [SensorBatch.of(info)], [HandleTruth.of(info)], [info]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        a = rng.uniform(-0.3, 0.3, 2) if action is None else action
        *_, info = env.step(a)
        batches.append(SensorBatch.of(info))
        truths.append(HandleTruth.of(info))
        infos.append(info)
    return concatenate(batches), concatenate(truths), infos


@pytest.mark.parametrize("human", ["impedance", "two_link"])
@pytest.mark.parametrize("excitation", [MULTISINE, NOISE, None])
def test_assist_and_excitation_reproduce_the_admittance_law(human, excitation):
    """M_r ẍ + D_r ẋ = u_int + assist, sample by sample, with the sensor's own arrays."""
    cfg = {"robot_mass": (2.0, 3.0), "robot_damping": (6.0, 9.0), "excitation": excitation}
    env = AdmittanceHandleEnv(human=human, config=cfg)
    s, tr, infos = _run(env, 100)
    lhs = np.array([2.0, 3.0]) * s.acceleration + np.array([6.0, 9.0]) * s.velocity
    np.testing.assert_allclose(lhs, tr.force_true + s.assist, rtol=1e-12, atol=1e-9)
    u = np.concatenate(
        [np.zeros((1, 2))] + [np.repeat(i["u_assist"][None], 10, 0) for i in infos[1:]]
    )
    if excitation is None:
        assert s.excitation is None
        np.testing.assert_array_equal(s.assist, u)
    else:
        np.testing.assert_allclose(s.assist, u + s.excitation, rtol=0, atol=1e-12)
        assert np.std(s.excitation) > 0.5 * excitation["rms"]
    # the excitation really moves the handle: the finite-difference acceleration (simulated,
    # from t_k to t_k+1) matches the commanded one at t_k, except at the step boundaries, where
    # the next action takes over (documented in the env)
    acc_fd = np.diff(s.velocity, axis=0) / np.diff(s.t)[:, None]
    inner = np.round(s.t[:-1] / 1e-3).astype(int) % 10 != 0
    np.testing.assert_allclose(
        acc_fd[inner], s.acceleration[:-1][inner], atol=1e-6 * np.abs(acc_fd).max()
    )


def _excitation_only(excitation, seconds=40.0, seed=0):
    env = AdmittanceHandleEnv(human="none", path="circle", config={"excitation": excitation})
    steps = round(seconds / 0.01)
    s, _, infos = _run(env, steps, seed=seed, action=np.zeros(2))
    return s, infos[0]


def test_multisine_rms_and_lines_match_the_config():
    s, info = _excitation_only(MULTISINE)
    e = s.excitation
    assert e.shape == (40001, 2)
    np.testing.assert_allclose(np.sqrt(np.mean(e**2, axis=0)), 1.0, rtol=0.02)
    np.testing.assert_allclose(e.mean(axis=0), 0.0, atol=0.02)
    lines = info["excitation_lines"]
    assert lines.shape == (2, 12)
    assert np.all((lines > 2.0) & (lines < 15.0))
    assert not set(lines[0]) & set(lines[1])  # disjoint per axis
    slots = np.geomspace(2.0, 15.0, 25)
    idx = np.searchsorted(slots, lines) - 1
    np.testing.assert_array_equal(idx[0], 2 * np.arange(12))  # x: even log slots
    np.testing.assert_array_equal(idx[1], 2 * np.arange(12) + 1)  # y: odd log slots
    # spectrum: all power at the listed lines (least squares on sin/cos at those frequencies)
    t = s.t
    for axis in range(2):
        w = 2 * np.pi * lines[axis]
        basis = np.hstack([np.sin(np.outer(t, w)), np.cos(np.outer(t, w))])
        coef, *_ = np.linalg.lstsq(basis, e[:, axis], rcond=None)
        np.testing.assert_allclose(basis @ coef, e[:, axis], atol=1e-9)
        amp = np.hypot(coef[:12], coef[12:])
        np.testing.assert_allclose(amp, np.sqrt(2 / 12), rtol=1e-9)
    # Hann-windowed periodogram: > 99 % of the power inside the band, axes uncorrelated
    f = np.fft.rfftfreq(len(t), d=1e-3)
    p = np.abs(np.fft.rfft(e * np.hanning(len(t))[:, None], axis=0)) ** 2
    inside = (f >= 1.9) & (f <= 15.1)  # band ± the window's main lobe
    assert np.all(p[inside].sum(0) / p.sum(0) > 0.99)
    assert abs(np.corrcoef(e.T)[0, 1]) < 0.05


def test_noise_rms_and_band():
    s, info = _excitation_only(NOISE, seconds=60.0)
    e = s.excitation
    assert "excitation_lines" in info and info["excitation_lines"].shape == (2, 0)
    np.testing.assert_allclose(np.sqrt(np.mean(e**2, axis=0)), 1.5, rtol=0.1)
    f = np.fft.rfftfreq(len(e), d=1e-3)
    p = np.abs(np.fft.rfft(e, axis=0)) ** 2
    # 2nd-order band-pass: most of the power in the band, little far outside it
    assert np.all(p[(f >= 3.0) & (f <= 20.0)].sum(0) / p.sum(0) > 0.75)
    assert np.all(p[(f < 1.0) | (f > 60.0)].sum(0) / p.sum(0) < 0.05)
    assert abs(np.corrcoef(e.T)[0, 1]) < 0.1


@pytest.mark.parametrize("kind", ["multisine", "noise"])
def test_identification_window(kind):
    exc = {"kind": kind, "rms": 1.0, "start": 0.5, "stop": 1.2}
    s, _ = _excitation_only(exc, seconds=2.0)
    on = (s.t >= 0.5 - 1e-9) & (s.t < 1.2 - 1e-9)
    assert np.all(s.excitation[~on] == 0.0)
    assert np.all(np.abs(s.excitation[on]).max(axis=0) > 0.3)


def test_excitation_leaves_the_human_draws_unchanged():
    """Same seed, with and without (multisine) excitation: same human, same desired path."""
    a = AdmittanceHandleEnv(human="impedance")
    b = AdmittanceHandleEnv(human="impedance", config={"excitation": MULTISINE})
    _, ia = a.reset(seed=5)
    _, ib = b.reset(seed=5)
    for key, val in ia["human_params"].items():
        np.testing.assert_array_equal(val, ib["human_params"][key])
    _, _, _, _, ia = a.step(np.zeros(2))
    _, _, _, _, ib = b.step(np.zeros(2))
    np.testing.assert_array_equal(HandleTruth.of(ia).x_d, HandleTruth.of(ib).x_d)
    assert not np.array_equal(SensorBatch.of(ia).position, SensorBatch.of(ib).position)


def test_seeded_excitation_is_reproducible_and_seed_dependent():
    env = AdmittanceHandleEnv(human="impedance", config={"excitation": NOISE})
    a = _run(env, 20, seed=1)[0].excitation
    b = _run(env, 20, seed=1)[0].excitation
    c = _run(env, 20, seed=2)[0].excitation
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    "exc,field",
    [
        ({"kind": "chirp"}, "kind"),
        ({"rms": -1.0}, "rms"),
        ({"rms": float("nan")}, "rms"),
        ({"rms": 1e6}, "rms"),
        ({"band": (0.0, 10.0)}, "band"),
        ({"band": (10.0, 5.0)}, "band"),
        ({"band": (2.0, 500.0)}, "band"),
        ({"band": (2.0,)}, "band"),
        ({"band": "low"}, "band"),
        ({"lines": 0}, "lines"),
        ({"lines": 2.5}, "lines"),
        ({"lines": 10**6}, "lines"),
        ({"start": -1.0}, "start"),
        ({"start": 2.0, "stop": 1.0}, "stop"),
        ({"stop": float("inf")}, "stop"),
        ({"amplitude": 1.0}, "amplitude"),
        ("multisine", "excitation"),
    ],
)
def test_invalid_excitation_names_the_field(exc, field):
    with pytest.raises(ValueError, match=field):
        AdmittanceHandleEnv(config={"excitation": exc})


@pytest.mark.parametrize("excitation", [MULTISINE, NOISE])
def test_checkers_pass_with_excitation(excitation):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("impenv/AdmittanceHandle-v0", config={"excitation": excitation})
        gym_check_env(env.unwrapped)
        sb3_check_env(AdmittanceHandleEnv(config={"excitation": excitation}), warn=True)


def test_impedance_human_matrices_are_its_parameters():
    env = AdmittanceHandleEnv(human="impedance")
    p = {"mass": (1.0, 2.0), "damping": (10.0, 20.0), "stiffness": (100.0, 300.0)}
    _, info = env.reset(seed=0, options={"human_params": p})
    for name in ("mass", "damping", "stiffness"):
        np.testing.assert_array_equal(info[f"human_{name}_matrix"], np.diag(p[name]))
        np.testing.assert_array_equal(info[f"human_{name}"], p[name])


def test_two_link_matrices_match_joint_space_energies():
    """Independent check of J⁻ᵀ X J⁻¹ by finite differences of the inverse kinematics:
    ½ Δxᵀ K Δx = ½ Δqᵀ K_q Δq and ½ ẋᵀ M ẋ = ½ q̇ᵀ M_q q̇ for small Cartesian Δx, ẋ."""
    env = AdmittanceHandleEnv(human="two_link", preset="high")
    env.reset(seed=0)
    for _ in range(37):
        *_, info = env.step(np.zeros(2))
    arm = env.human
    q1, q2, _, _ = arm.joint_state()
    l1, l2 = ARM_LENGTHS
    hand = arm.shoulder + np.array(
        [l1 * np.cos(q1) + l2 * np.cos(q1 + q2), l1 * np.sin(q1) + l2 * np.sin(q1 + q2)]
    )
    k_c, d_c, m_c = (info[f"human_{n}_matrix"] for n in ("stiffness", "damping", "mass"))
    for mat in (k_c, d_c, m_c):
        np.testing.assert_allclose(mat, mat.T, rtol=1e-9)
        assert np.all(np.linalg.eigvalsh(mat) > 0)
    np.testing.assert_array_equal(np.diag(k_c), info["human_stiffness"])
    q0 = np.array(arm.inverse_kinematics(hand))
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(5):
        dx = rng.standard_normal(2) * eps
        dq = np.array(arm.inverse_kinematics(hand + dx)) - q0
        np.testing.assert_allclose(dx @ k_c @ dx, dq @ arm.kq @ dq, rtol=1e-4)
        np.testing.assert_allclose(dx @ d_c @ dx, dq @ arm.dq_gain @ dq, rtol=1e-4)
        np.testing.assert_allclose(
            dx @ m_c @ dx, dq @ arm.mass_matrix(np.array(q2)) @ dq, rtol=1e-4
        )
