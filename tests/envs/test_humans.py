"""Simulated humans: parameter draws, arm kinematics/dynamics, perturbation-measured impedance."""

import numpy as np
import pytest

from impenv.contracts import HandleTruth, SensorBatch
from impenv.envs import humans
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.humans import (
    ARM_K0,
    ARM_LENGTHS,
    ARM_SHOULDER,
    MOMENT_ARMS,
    TABLE_I,
    TwoLinkArmHuman,
    arm_model,
)
from impenv.envs.perturbation import perturbation_test


@pytest.mark.parametrize("preset", ["low", "high"])
def test_perturbation_recovers_impedance_human(preset):
    params = {"stiffness": (300.0, 450.0), "damping": (20.0, 35.0), "mass": (1.2, 2.0)}
    if preset == "low":
        params = {}
    res = perturbation_test("impedance", preset, seed=3, human_params=params)
    np.testing.assert_allclose(res.stiffness, res.model_stiffness, rtol=0.05)
    np.testing.assert_allclose(res.damping, res.model_damping, rtol=0.05)
    if params:
        np.testing.assert_allclose(res.model_stiffness, params["stiffness"])


@pytest.mark.parametrize("preset", ["low", "high"])
def test_two_link_hand_impedance_matches_table_one(preset):
    res = perturbation_test("two_link", preset, seed=0, human_params={"u_cns": 50.0})
    np.testing.assert_allclose(res.stiffness, TABLE_I[preset]["stiffness"], rtol=0.30)
    np.testing.assert_allclose(res.damping, TABLE_I[preset]["damping"], rtol=0.30)
    # the measured values also agree with the arm's own J^-T K_q J^-1 (mean along the path)
    np.testing.assert_allclose(res.stiffness, res.model_stiffness, rtol=0.12)


def _arm(preset="low"):
    env = AdmittanceHandleEnv(human="two_link", preset=preset)
    env.reset(seed=0)
    return env, env.human


def test_arm_kinematics_round_trip_and_jacobian():
    _, arm = _arm()
    x = np.array([[0.0, 0.0], [0.08, -0.05], [-0.1, 0.1]])
    q1, q2 = arm.inverse_kinematics(x)
    l1, l2 = ARM_LENGTHS
    fk = arm.shoulder + np.stack(
        [l1 * np.cos(q1) + l2 * np.cos(q1 + q2), l1 * np.sin(q1) + l2 * np.sin(q1 + q2)], -1
    )
    np.testing.assert_allclose(fk, x, atol=1e-12)
    assert np.all(q2 > 0)  # elbow flexed, pointing outward
    eps = 1e-6
    j = arm.jacobian(q1, q2)
    for col, (d1, d2) in enumerate(((eps, 0), (0, eps))):
        xp = np.stack(
            [
                l1 * np.cos(q1 + d1) + l2 * np.cos(q1 + d1 + q2 + d2),
                l1 * np.sin(q1 + d1) + l2 * np.sin(q1 + d1 + q2 + d2),
            ],
            -1,
        )
        xm = np.stack(
            [
                l1 * np.cos(q1 - d1) + l2 * np.cos(q1 - d1 + q2 - d2),
                l1 * np.sin(q1 - d1) + l2 * np.sin(q1 - d1 + q2 - d2),
            ],
            -1,
        )
        np.testing.assert_allclose(j[:, :, col], (xp - xm) / (2 * eps), atol=1e-8)


def test_arm_joint_impedance_from_muscles():
    env, arm = _arm("high")
    env.reset(seed=0, options={"human_params": {"u_cns": 20.0}})
    k_muscle = ARM_K0["high"] * (1 + 0.035 * 20.0)
    expected = sum(k_muscle * np.outer(a, a) for a in MOMENT_ARMS)
    np.testing.assert_allclose(arm.kq, expected, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(arm.kq) > 0)
    np.testing.assert_allclose(arm.dq_gain, arm.kq / 12.0)
    _m, d, k = arm.impedance()
    np.testing.assert_allclose(d, k / 12.0)
    assert np.all(np.linalg.eigvalsh(arm.mass_matrix(np.array(1.0))) > 0)


def test_arm_inverse_dynamics_matches_pymunk():
    """With an exact internal model (no feedforward error, no noise) the feedforward alone
    moves the pymunk arm and the handle along the path: at the lowest stiffness the hand stays
    well under a millimetre from x_d — a check of the inverse dynamics (arm + handle model)
    against pymunk's rigid-body simulation."""
    env = AdmittanceHandleEnv(
        human="two_link", preset="low", config={"neural_noise": 0.0, "handle_model": 1.0}
    )
    env.reset(seed=0, options={"human_params": {"ff_error": (0.0, 0.0), "u_cns": 0.0}})
    err = []
    for _ in range(300):
        *_, info = env.step(np.zeros(2))
        err.append(SensorBatch.of(info).position - HandleTruth.of(info).x_d)
    rms = np.sqrt(np.mean(np.sum(np.concatenate(err) ** 2, axis=1)))
    assert rms < 1e-3
    # a wrong internal model (20 % feedforward error) tracks clearly worse
    env.reset(seed=0, options={"human_params": {"ff_error": (0.2, -0.2), "u_cns": 0.0}})
    err = []
    for _ in range(300):
        *_, info = env.step(np.zeros(2))
        err.append(SensorBatch.of(info).position - HandleTruth.of(info).x_d)
    assert np.sqrt(np.mean(np.sum(np.concatenate(err) ** 2, axis=1))) > 2 * rms


def test_unadapted_arm_deviates_like_an_impedance_under_the_handle_load():
    """Without the handle in its internal model (the default) the arm's impedance must absorb
    the handle's dynamics: the deviation from x_d is of the order of the quasi-static
    |M_r ẍ_d + D_r ẋ_d| / k and far larger than for the adapted arm."""
    rms = {}
    for handle_model in (0.0, 1.0):
        env = AdmittanceHandleEnv(
            human="two_link",
            preset="low",
            config={"neural_noise": 0.0, "handle_model": handle_model},
        )
        env.reset(seed=0, options={"human_params": {"ff_error": (0.0, 0.0)}})
        err = []
        for _ in range(300):
            *_, info = env.step(np.zeros(2))
            err.append(SensorBatch.of(info).position - HandleTruth.of(info).x_d)
        rms[handle_model] = np.sqrt(np.mean(np.sum(np.concatenate(err) ** 2, axis=1)))
    assert rms[0.0] > 5 * rms[1.0]
    assert 5e-4 < rms[0.0] < 1e-2


@pytest.mark.parametrize("human", ["impedance", "two_link"])
def test_parameter_draws_use_np_random_and_ranges(human):
    env = AdmittanceHandleEnv(human=human, config={"human_param_range": 0.2})
    draws = []
    for seed in range(20):
        _, info = env.reset(seed=seed)
        draws.append(np.concatenate([info["human_stiffness"], info["human_damping"]]))
    draws = np.array(draws)
    assert np.unique(draws[:, 0]).size == 20  # different per seed
    _, info_a = env.reset(seed=5)
    np.testing.assert_array_equal(
        np.concatenate([info_a["human_stiffness"], info_a["human_damping"]]), draws[5]
    )
    if human == "impedance":
        nominal = np.array(TABLE_I["low"]["stiffness"])
        assert np.all(draws[:, :2] >= 0.8 * nominal) and np.all(draws[:, :2] <= 1.2 * nominal)
    fixed = AdmittanceHandleEnv(human=human, config={"human_param_range": 0.0})
    s = [fixed.reset(seed=i)[1]["human_stiffness"] for i in range(2)]
    np.testing.assert_allclose(s[0], s[1], rtol=1e-6)


def test_reset_options_fix_parameters():
    env = AdmittanceHandleEnv(human="impedance")
    fix = {"mass": 2.5, "damping": (30.0, 40.0), "stiffness": (400.0, 500.0)}
    _, info = env.reset(seed=1, options={"human_params": fix})
    np.testing.assert_allclose(info["human_mass"], [2.5, 2.5])
    np.testing.assert_allclose(info["human_stiffness"], [400.0, 500.0])
    _, info = env.reset(seed=2, options={"human_params": fix})
    np.testing.assert_allclose(info["human_damping"], [30.0, 40.0])
    with pytest.raises(ValueError, match="u_cns"):
        env.reset(options={"human_params": {"u_cns": 3.0}})
    with pytest.raises(ValueError, match="stiffness"):
        env.reset(options={"human_params": {"stiffness": -1.0}})
    arm = AdmittanceHandleEnv(human="two_link")
    with pytest.raises(ValueError, match="u_cns"):
        arm.reset(options={"human_params": {"u_cns": -1.0}})


def test_signal_dependent_noise_scales_with_force():
    """The neural noise is multiplicative: zero muscle force gives zero noise, and the force
    fluctuation grows with the noise coefficient."""

    def force_spread(noise):
        env = AdmittanceHandleEnv(human="impedance", preset="high", config={"force_noise_std": 0.0})
        env.reset(seed=0, options={"human_params": {"noise": noise, "ff_error": 0.0}})
        f = []
        for _ in range(200):
            *_, info = env.step(np.zeros(2))
            f.append(HandleTruth.of(info).force_true)
        f = np.concatenate(f)
        return np.std(np.diff(f, axis=0))

    s0, s1, s2 = force_spread(0.0), force_spread(0.05), force_spread(0.2)
    assert s0 < s1 < s2


def test_arm_reach_validation():
    with pytest.raises(ValueError, match="shoulder"):
        AdmittanceHandleEnv(human="two_link", config={"shoulder": (0.0, -0.9)})
    assert isinstance(AdmittanceHandleEnv(human="two_link").human, TwoLinkArmHuman)


def test_cartesian_stiffness_is_the_joint_stiffness_seen_at_the_hand():
    """K_x = J⁻ᵀ K_q J⁻¹ against finite differences: a small hand displacement δx moves the
    joints by δq = IK(x + δx) - IK(x); the restoring joint torque K_q δq appears at the hand as
    F = J⁻ᵀ K_q δq."""
    shoulder = np.array(ARM_SHOULDER)
    x = np.array([0.03, -0.02])
    q1, q2 = arm_model.inverse_kinematics(x, shoulder)
    kq, dq_gain = arm_model.joint_impedance(ARM_K0["low"], 50.0)
    mass, damping, stiffness = arm_model.cartesian_impedance(float(q1), float(q2), dq_gain, kq)
    jinv_t = np.linalg.inv(arm_model.jacobian(q1, q2)).T
    eps = 1e-7
    for axis in range(2):
        dx = np.zeros(2)
        dx[axis] = eps
        p1, p2 = arm_model.inverse_kinematics(x + dx, shoulder)
        m1, m2 = arm_model.inverse_kinematics(x - dx, shoulder)
        dq = np.array([p1 - m1, p2 - m2]) / 2
        np.testing.assert_allclose(jinv_t @ kq @ dq / eps, stiffness[:, axis], rtol=1e-6)
    np.testing.assert_allclose(damping, stiffness / 12.0, rtol=1e-12)
    for m in (mass, damping, stiffness):
        np.testing.assert_allclose(m, m.T, atol=1e-9 * np.abs(m).max())
        assert np.all(np.linalg.eigvalsh(m) > 0)


def test_posture_bounds_bound_every_posture_on_the_path():
    env, arm = _arm("high")
    outline = env.path.outline(2000)  # the postures the env's check_path uses
    m_min, k_unit = arm_model.posture_bounds(outline[::10], arm.shoulder)
    elbow = arm_model.elbow_position(arm.inverse_kinematics(outline)[0], arm.shoulder)
    np.testing.assert_allclose(np.linalg.norm(elbow - arm.shoulder, axis=1), ARM_LENGTHS[0])
    np.testing.assert_allclose(np.linalg.norm(outline - elbow, axis=1), ARM_LENGTHS[1])
    m_hand, _, k_hand = arm.hand_bounds(None)
    assert m_hand == m_min
    for _ in range(50):  # along the path the actual impedance stays inside the bounds
        *_, info = env.step(np.zeros(2))
        assert np.linalg.eigvalsh(info["human_mass_matrix"])[0] >= 0.99 * m_min
        assert np.linalg.eigvalsh(info["human_stiffness_matrix"])[-1] <= 1.01 * k_hand
    assert k_unit > 0


def test_public_names_stay_importable_from_the_package():
    """What other modules import from impenv.envs.humans (batched env, perturbation test,
    benchmarks, tests) is re-exported by the package."""
    names = {
        "ARM_COM", "ARM_LENGTHS", "ARM_U_CNS", "ARM_K0", "MOMENT_ARMS", "TABLE_I", "PRESETS",
        "IMPEDANCE_HAND_MASS", "HUMANS", "Human", "TwoLinkArmHuman", "ImpedanceHuman",
        "NoHuman", "coupled_rates", "check_param_keys", "SHARED_CONFIG",
    }  # fmt: skip
    assert names <= set(humans.__all__)
    assert all(hasattr(humans, n) for n in humans.__all__)
    assert humans.HUMANS["two_link"] is humans.TwoLinkArmHuman
    assert humans.TwoLinkArmHuman.jacobian is arm_model.jacobian
