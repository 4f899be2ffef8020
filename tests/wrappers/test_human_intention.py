"""HumanIntention on the AdmittanceHandle and on a minimal env following the sensor contract."""

from __future__ import annotations

import copy
import pickle
import warnings
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.estimators.gp.estimator import IntentionEstimator
from impenv.estimators.identification import HandImpedanceIdentifier
from impenv.wrappers.human_intention import HumanIntention


class ContractEnv(gym.Env):
    """1 kHz impedance human (m ë + d ė + k e) on an admittance handle, 10 samples per step.

    x_d is a 4 cm circle of period 2.4 s; ``path_phase`` counts its repetitions.
    """

    metadata: ClassVar[dict] = {"render_modes": [], "render_fps": 100}

    def __init__(self, n_sub=10):
        self.n_sub = n_sub
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.period = 2.4

    def _xd(self, t):
        w = 2 * np.pi / self.period
        xd = 0.04 * np.array([np.cos(w * t), np.sin(w * t)])
        vd = 0.04 * w * np.array([-np.sin(w * t), np.cos(w * t)])
        return xd, vd, -(w**2) * xd

    def _sample(self):
        xd, vd, ad = self._xd(self.t)
        a = (1.5 * ad + 10 * (vd - self.v) + 130 * (xd - self.x) - 6 * self.v) / 3.5
        u = 2.0 * a + 6 * self.v
        return a, u, xd

    def _info(self, rows):
        arr = {k: np.array([r[k] for r in rows]) for k in rows[0]}
        sensor = {k: arr[k] for k in ("t", "position", "velocity", "acceleration", "force")}
        return {
            "sensor": SensorBatch(**sensor),
            "x_d": arr["x_d"][-1],
            "path_duration": self.period,
            "path_phase": self.t / self.period,
        }

    def _record(self, a, u, xd):
        return {
            "t": self.t,
            "position": self.x.copy(),
            "velocity": self.v.copy(),
            "acceleration": a,
            "force": u,
            "x_d": xd,
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        self.t = 0.0
        self.x, self.v, _ = self._xd(0.0)
        a, u, xd = self._sample()
        return self.x.astype(np.float32), self._info([self._record(a, u, xd)])

    def step(self, action):
        rows = []
        for _ in range(self.n_sub):
            a, u, _ = self._sample()
            self.v = self.v + 1e-3 * a
            self.x = self.x + 1e-3 * self.v
            self.k += 1
            self.t = self.k * 1e-3
            a, u, xd = self._sample()
            rows.append(self._record(a, u, xd))
        return self.x.astype(np.float32), 0.0, False, False, self._info(rows)


def _quiet(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # gymnasium always notes that a wrapped env is not its unwrapped version; that notice
        # is about check_env itself, every other warning fails the test
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        fn()


@pytest.mark.parametrize("update", ["online", "first_repetition"])
def test_check_env_passes_on_wrapped_admittance_handle(update):
    _quiet(
        lambda: check_env(
            HumanIntention(AdmittanceHandleEnv(), update=update), skip_render_check=True
        )
    )
    _quiet(lambda: sb3_check_env(HumanIntention(AdmittanceHandleEnv(), update=update)))


def test_observation_layout_and_intention_on_admittance_handle():
    # priors near Table I "low" (the env draws the human within ±10 % of it)
    env = HumanIntention(
        AdmittanceHandleEnv(human="impedance", preset="low"),
        stride=5,
        mu_m=1.5,
        mu_d=(9.9, 12.4),
        mu_k=(118.7, 148.4),
    )
    assert env.observation_space.shape == (14,)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    offsets, truth = [], []
    for i in range(400):
        obs, _, _, _, info = env.step(np.zeros(2, np.float32))
        assert env.observation_space.contains(obs)
        if i >= 200:
            offsets.append(obs[6:8])
            truth.append(info["x_d"] - obs[:2])
    offsets, truth = np.array(offsets), np.array(truth)
    err = np.sqrt(np.mean((offsets - truth) ** 2))
    assert err < 0.5 * np.sqrt(np.mean(truth**2))  # far better than x̂_d = x
    assert np.all(obs[8:10] > 0) and np.all(obs[12:14] > 0)


def test_stride_counts_samples_across_steps():
    env = HumanIntention(ContractEnv(), stride=3)
    env.reset(seed=0)
    for _ in range(7):
        env.step(env.action_space.sample())
    total = 1 + 7 * 10
    assert env.estimator.n_samples == len(range(0, total, 3))


def test_first_repetition_stops_updating_and_frozen_never_updates():
    env = HumanIntention(ContractEnv(), update="first_repetition", stride=10)
    env.reset(seed=0)
    for _ in range(480):  # two periods
        env.step(env.action_space.sample())
    n_first = env.estimator.n_samples
    assert n_first == len(range(0, 2400, 10))  # t < 2.4 s: samples 0 … 2399
    fitted = env.estimator
    frozen = HumanIntention(ContractEnv(), update="frozen", estimator=fitted)
    obs, _ = frozen.reset(seed=0)
    for _ in range(50):
        obs, *_ = frozen.step(frozen.action_space.sample())
    assert fitted.n_samples == n_first
    assert np.any(obs[2:] != 0)
    timed = HumanIntention(ContractEnv(), update="first_repetition", until_time=0.5)
    timed.reset(seed=0)
    for _ in range(100):
        timed.step(timed.action_space.sample())
    assert timed.estimator.n_samples == len(range(0, 500, 10))


def test_naive_model_has_zero_intention_features_and_wrapper_pickles():
    env = HumanIntention(ContractEnv(), model="naive")
    env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
    np.testing.assert_array_equal(obs[2:6], 0.0)
    assert obs[6] != 0.0
    clone = pickle.loads(pickle.dumps(env))
    assert clone.estimator.n_samples == env.estimator.n_samples


def test_non_finite_sensor_samples_do_not_crash():
    class Broken(ContractEnv):
        def _info(self, rows):
            info = super()._info(rows)
            SensorBatch.of(info).force[0] = np.nan
            return info

    env = HumanIntention(Broken(), stride=1)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert np.all(np.isfinite(obs)) and env.estimator.n_skipped == 6


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"update": "sometimes"}, "update"),
        ({"update": "frozen"}, "estimator"),
        ({"stride": 0}, "stride"),
        ({"model": "svm"}, "model"),
        ({"max_force": -1.0}, "max_force"),
        ({"mu_k": -3.0}, "mu_k"),
        ({"until_phase": float("nan")}, "until_phase"),
        ({"until_phase": float("inf")}, "until_phase"),
        ({"until_phase": 0.0}, "until_phase"),
        ({"until_phase": -1.0}, "until_phase"),
        ({"update": "first_repetition", "until_phase": float("nan")}, "until_phase"),
    ],
)
def test_invalid_configuration(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HumanIntention(ContractEnv(), **kwargs)


def test_prefitted_estimator_is_kept_with_reset_estimator_false():
    est = IntentionEstimator()
    est.update([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.5])
    env = HumanIntention(ContractEnv(), estimator=est, reset_estimator=False)
    env.reset(seed=0)
    assert est.n_samples == 2  # the old sample plus the reset sample


def test_coupled_prior_on_two_link_arm_beats_the_diagonal_model():
    # the arm's Cartesian impedance J⁻ᵀ X J⁻¹ at the start posture (truth, coupled)
    probe = AdmittanceHandleEnv(human="two_link", preset="low")
    probe.reset(seed=3)
    arm = probe.unwrapped.human
    q1, q2, _, _ = arm.joint_state()
    jinv = np.linalg.inv(arm.jacobian(np.array(q1), np.array(q2)))
    m, d, k = (jinv.T @ x @ jinv for x in (arm.mass_matrix(np.array(q2)), arm.dq_gain, arm.kq))
    assert abs(k[0, 1]) > 0.2 * k[0, 0]  # strongly coupled
    ratios = {}
    for name, kw in {
        "coupled": {"mu_m": m, "mu_d": d, "mu_k": k},
        "diagonal": {"mu_m": np.diag(m), "mu_d": np.diag(d), "mu_k": np.diag(k)},
    }.items():
        env = HumanIntention(AdmittanceHandleEnv(human="two_link", preset="low"), **kw)
        env.reset(seed=3)
        offsets, truth = [], []
        for i in range(600):
            obs, _, _, _, info = env.step(np.zeros(2, np.float32))
            if i >= 300:
                offsets.append(obs[6:8])
                truth.append(info["x_d"] - obs[:2])
        offsets, truth = np.array(offsets), np.array(truth)
        ratios[name] = np.sqrt(np.mean((offsets - truth) ** 2) / np.mean(truth**2))
    # measured 0.46 (coupled) vs 0.55 (diagonal) on the paper path, repetitions 1.25-2.5
    assert ratios["coupled"] < 0.5 and ratios["coupled"] < 0.9 * ratios["diagonal"], ratios
    _quiet(
        lambda: check_env(
            HumanIntention(AdmittanceHandleEnv(human="two_link"), mu_k=k), skip_render_check=True
        )
    )


# ------------------------------------------------------------------ probing and copies
EXCITED = {"excitation": {"kind": "multisine", "rms": 1.0, "band": (2.0, 15.0), "lines": 12}}


def _run(env, steps, seed=None):
    obs = None
    if seed is not None:
        obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(np.zeros(2, np.float32))
        out.append((obs, info["x_d"]))
    return out


def test_probing_wrapper_identifies_the_hand_and_tracks_the_intention():
    env = HumanIntention(
        AdmittanceHandleEnv(human="impedance", preset="low", path="flower", config=EXCITED),
        impedance="identify",
    )
    layout = env.observation_layout
    rows = _run(env, 2000, seed=0)
    est = env.estimator
    assert est.split_excitation and est.gp_every == 10 and est.dt == 1e-3
    assert est.impedance_estimate.valid and est.n_rebuilds >= 1
    assert est.n_samples == 1 + 2000 * 10  # every 1 kHz sample went through the split
    late = rows[1000:]
    off = np.array([o[layout.slice("intention_error")] for o, _ in late])
    truth = np.array([xd - o[layout.slice("position")] for o, xd in late])
    std = np.array([o[layout.slice("intention_std")] for o, _ in late])
    assert np.sqrt(np.mean((off - truth) ** 2) / np.mean(truth**2)) < 0.45  # measured 0.32
    assert np.mean(np.abs(off - truth) <= 2 * std) > 0.8  # measured 0.89
    assert np.all(np.isfinite(off))


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
@pytest.mark.parametrize("kwargs", [{}, {"impedance": "identify"}])
def test_mid_episode_copies_continue_bit_identically(how, kwargs):
    env = HumanIntention(ContractEnv(), **kwargs)
    _run(env, 50, seed=0)
    blob = pickle.dumps(env)
    clone = pickle.loads(blob) if how == "pickle" else copy.deepcopy(env)
    assert len(blob) < 1_500_000
    a, b = _run(env, 30), _run(clone, 30)
    for (oa, _), (ob, _) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)


@pytest.mark.parametrize("kwargs", [{}, {"impedance": "identify"}])
def test_clone_after_reset_gives_the_features_of_the_original(kwargs):
    cfg = EXCITED if kwargs else None
    env = HumanIntention(AdmittanceHandleEnv(config=cfg), **kwargs)
    _run(env, 300, seed=1)
    blob = pickle.dumps(env)
    # the identifier's posture model keeps two (480, 480) long-run moment covariances
    assert len(blob) < (8_000_000 if kwargs else 2_000_000)
    clone = pickle.loads(blob)
    a, b = _run(env, 100, seed=0), _run(clone, 100, seed=0)
    for (oa, _), (ob, _) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)


def _periodic_excitation(path="paper"):
    period = AdmittanceHandleEnv(path=path).path.duration
    exc = {"kind": "multisine", "rms": 1.0, "band": (2.0, 8.0), "lines": 12, "period": period}
    return {"excitation": exc}, period


def test_identifier_takes_band_and_period_from_the_env_excitation_config():
    cfg, period = _periodic_excitation()
    env = HumanIntention(AdmittanceHandleEnv(config=cfg), impedance="identify")
    idf = env.estimator.identifier
    assert idf.band == (2.0, 8.0)
    assert idf.period == pytest.approx(period, abs=0.5e-3)  # rounded to whole samples
    # the posture model, and the env's grasp spring-damper as the known coupling
    assert idf.posture is True
    grasp = AdmittanceHandleEnv(config=cfg).config
    assert idf.coupling == (grasp["grasp_stiffness"], grasp["grasp_damping"])
    # identifier_kwargs win over the env config
    env = HumanIntention(
        AdmittanceHandleEnv(config={**cfg, "grasp_stiffness": 2e5}),
        impedance="identify",
        identifier_kwargs={"period": None, "band": (3.0, 9.0), "posture": False},
    )
    assert env.estimator.identifier.period is None
    assert env.estimator.identifier.band == (3.0, 9.0)
    assert env.estimator.identifier.posture is False
    assert env.estimator.identifier.coupling == (2e5, grasp["grasp_damping"])
    # no period in the env's excitation: no differencing; no excitation: identifier defaults
    env = HumanIntention(AdmittanceHandleEnv(config=EXCITED), impedance="identify")
    assert env.estimator.identifier.period is None
    assert env.estimator.identifier.band == (2.0, 15.0)
    env = HumanIntention(AdmittanceHandleEnv(), impedance="identify")
    assert env.estimator.identifier.period is None
    # given impedance: no identifier at all
    assert (
        HumanIntention(AdmittanceHandleEnv(config=cfg), split_excitation=True).estimator.identifier
        is None
    )


def test_periodic_env_excitation_lets_the_wrapper_identify_the_two_link_arm():
    """Against the env's ground truth: with the period passed on, K is identified within
    10 % after 20 s; the same stream without differencing over the period does not give a
    valid estimate yet."""
    cfg, _ = _periodic_excitation()
    env = HumanIntention(
        AdmittanceHandleEnv(human="two_link", preset="low", config=cfg), impedance="identify"
    )
    plain = HandImpedanceIdentifier(2, 1e-3, band=(2.0, 8.0))
    env.reset(seed=0)
    stiffness = []
    for _ in range(2000):
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        s = SensorBatch.of(info)
        plain.update_batch(s.position, s.velocity, s.acceleration, s.force, s.excitation)
        stiffness.append(info["human_stiffness_matrix"])
    truth = np.mean(stiffness, axis=0)
    est = env.estimator.identifier.estimate()
    assert est.valid
    assert np.linalg.norm(est.stiffness - truth) / np.linalg.norm(truth) < 0.1  # measured 0.02
    assert not plain.estimate().valid
