"""Probing intention controller: the hand observer, the law, identification and the policy."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import impenv  # noqa: F401
from agents.controllers import (
    HandleModel,
    HandObserver,
    ImpedanceObserverController,
    ObserverGains,
    ProbeSettings,
    ProbingController,
)
from agents.evaluate import episode_metrics, run_episode
from agents.metrics import handle_samples
from agents.policies import PolicyError, build_policy
from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import OBSERVATION_LAYOUT, AdmittanceHandleEnv
from impenv.wrappers.human_intention import HumanIntention

HANDLE = HandleModel(np.array([2.0, 3.0]), np.array([6.0, 4.0]), 20.0, 0.01)
M = np.array([[1.5, -0.2], [-0.2, 1.1]])
D = np.array([[40.0, -10.0], [-10.0, 50.0]])
K = np.array([[600.0, -200.0], [-200.0, 700.0]])


def _ode_truth(forces, dt):
    """e(t_k) of M ë + D ė + K e = u, u held over each period, by an adaptive ODE solver."""
    z, out = np.zeros(4), []
    m_inv = np.linalg.inv(M)
    for u in forces:

        def rhs(_t, y, u=u):
            return np.concatenate([y[2:], m_inv @ (u - D @ y[2:] - K @ y[:2])])

        z = solve_ivp(rhs, (0.0, dt), z, rtol=1e-10, atol=1e-13).y[:, -1]
        out.append(z.copy())
    return np.array(out)


def test_hand_observer_is_the_exact_discretisation_of_the_hand_model():
    dt = 0.01
    forces = np.random.default_rng(0).normal(0.0, 1.0, size=(60, 2))
    obs = HandObserver(dt)
    obs.set_impedance(M, D, K)
    obs.start(np.zeros((1, 2)))
    got = []
    for u in forces:
        obs.step(u[None])
        e, de = obs.offset()
        got.append(np.concatenate([e[0], de[0]]))
    truth = _ode_truth(forces, dt)
    scale = np.abs(truth).max(axis=0)
    assert np.max(np.abs(np.array(got) - truth) / scale) < 1e-6
    # the pitfall: explicit Euler at the agent period is far off for a stiff hand (ω dt ≈ 0.7)
    z, euler = np.zeros(4), []
    m_inv = np.linalg.inv(M)
    for u in forces:
        z = z + dt * np.concatenate([z[2:], m_inv @ (u - D @ z[2:] - K @ z[:2])])
        euler.append(z.copy())
    assert np.max(np.abs(np.array(euler) - truth) / scale) > 0.1


def test_hand_observer_starts_at_the_quasi_static_offset_and_rejects_bad_matrices():
    obs = HandObserver(0.01)
    obs.set_impedance(M, D, K)
    u = np.array([[1.0, -2.0]])
    obs.start(u)
    e, de = obs.offset()
    np.testing.assert_allclose(e[0], np.linalg.solve(K, u[0]))
    np.testing.assert_array_equal(de, 0.0)
    with pytest.raises(ValueError, match="finite"):
        obs.set_impedance(M, D, np.full((2, 2), np.nan))
    obs.set_impedance(-M, D, -K)  # indefinite estimates are floored, never unstable
    assert np.all(np.linalg.eigvalsh(obs.matrices[0]) >= 0.05)
    assert np.all(np.linalg.eigvalsh(obs.matrices[2]) >= 1.0)


def test_observer_law_first_step_closed_form():
    gains = ObserverGains(stiffness=100.0, damping=5.0, feedforward=0.5)
    ctrl = ImpedanceObserverController(HANDLE, gains, impedance=(M, D, K))
    v, u = np.array([0.05, -0.02]), np.array([1.0, 0.5])
    obs = np.concatenate([[0.01, 0.0], v, u])
    action, _ = ctrl.predict(obs, episode_start=True)
    # start: e = K⁻¹ u, ė = 0, v̂_d = v, â_d = 0
    expect = (0.5 * HANDLE.robot_damping * v + 100.0 * np.linalg.solve(K, u)) / 20.0
    np.testing.assert_allclose(action, expect, rtol=1e-6)


def _estimate(valid, scale=1.0):
    return SimpleNamespace(valid=valid, mass=scale * M, damping=scale * D, stiffness=scale * K)


def test_the_identified_impedance_is_adopted_kept_while_invalid_and_reset_per_episode():
    source = SimpleNamespace(impedance="identify", impedance_estimate=None)
    ctrl = ImpedanceObserverController(HANDLE, source=source)
    obs = np.zeros(6)
    ctrl.predict(obs, episode_start=True)
    prior = ctrl.observer.matrices
    np.testing.assert_allclose(prior[2], 300.0 * np.eye(2))
    source.impedance_estimate = _estimate(False, 2.0)  # not valid: the prior stays
    ctrl.predict(obs)
    assert not ctrl.identified and ctrl.identified_at is None
    np.testing.assert_allclose(ctrl.observer.matrices[2], prior[2])
    for _ in range(3):
        ctrl.predict(obs)
    source.impedance_estimate = _estimate(True)
    ctrl.predict(obs)  # 5th step after the start
    assert ctrl.identified and ctrl.identified_at == pytest.approx(0.05)
    np.testing.assert_allclose(ctrl.observer.matrices[2], K)
    source.impedance_estimate = _estimate(False, 3.0)  # a later invalid estimate: kept
    ctrl.predict(obs)
    np.testing.assert_allclose(ctrl.observer.matrices[2], K)
    source.impedance_estimate = None
    ctrl.predict(obs, episode_start=True)  # a new episode: back to the prior
    assert not ctrl.identified
    np.testing.assert_allclose(ctrl.observer.matrices[2], prior[2])
    with pytest.raises(ValueError, match="identify"):
        ImpedanceObserverController(HANDLE, source=SimpleNamespace(impedance="given"))


def test_probing_turns_the_excitation_on_identifies_within_the_phase_and_beats_passive():
    """Impedance human, low preset, 7 s: 6 s probing phase (default), then assisted."""
    steps = 700
    env = gym.make("impenv/AdmittanceHandle-v0", human="impedance", preset="low")
    policy, wrapped = build_policy("probing", env)
    assert isinstance(policy, ProbingController)
    assert wrapped.get_wrapper_attr("estimator").impedance == "identify"
    assert env.unwrapped.config["excitation"] == ProbeSettings().excitation()
    ep = run_episode(wrapped, policy, seed=1, max_steps=steps)
    excitation = np.concatenate([SensorBatch.of(i).excitation for i in ep.infos])
    t = np.concatenate([SensorBatch.of(i).t for i in ep.infos])
    duration = policy.probe.duration
    assert np.sqrt(np.mean(excitation[t < duration] ** 2)) > 0.8  # 1 N rms per axis ...
    assert np.all(excitation[t >= duration] == 0.0)  # ... only during the phase
    assert policy.identified and policy.identified_at <= duration
    truth = ep.infos[-1]["human_stiffness_matrix"]
    k_used = policy.observer.matrices[2]
    assert np.linalg.norm(k_used - truth) / np.linalg.norm(truth) < 0.5
    probing = episode_metrics(ep, wrapped)["human_effort"]

    env = gym.make("impenv/AdmittanceHandle-v0", human="impedance", preset="low")
    passive_policy, env = build_policy("passive", env)
    passive_ep = run_episode(env, passive_policy, seed=1, max_steps=steps)
    passive = episode_metrics(passive_ep, env)["human_effort"]
    assert probing < passive  # the excitation's effort counted (true u_int, phase included)
    s = handle_samples(ep)
    after = s["t"] >= duration
    assert np.linalg.norm(s["force"][after], axis=1).mean() < 0.3 * passive


def test_intention_with_probe_true_is_the_probing_policy():
    policy, _ = build_policy(
        "intention", gym.make("impenv/AdmittanceHandle-v0"), {"probe": True, "rms": 0.5}
    )
    assert isinstance(policy, ProbingController) and policy.probe.rms == 0.5
    policy, _ = build_policy("intention", gym.make("impenv/AdmittanceHandle-v0"), {"probe": False})
    assert not isinstance(policy, ImpedanceObserverController)


class NoProbeHandle(gym.Env):
    """An env with the AdmittanceHandle layout and config but no way to excite the handle."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (6,))
    action_space = gym.spaces.Box(-1.0, 1.0, (2,))
    observation_layout = OBSERVATION_LAYOUT
    config = AdmittanceHandleEnv.default_config()


@pytest.mark.parametrize(
    ("spec", "kwargs", "wrapper_kwargs", "env", "match"),
    [
        ("probing", {"rms": 25.0}, {}, None, r"excitation\['rms'\] must lie in \[0, 20"),
        ("probing", {"band": [2.0, 900.0]}, {}, None, "Nyquist"),
        ("probing", {"duration": 0.0}, {}, None, "probe duration must be"),
        ("probing", {"stiffness": -1.0}, {}, None, "observer gain stiffness"),
        ("probing", {"gain": 1.0}, {}, None, r"unknown probing option\(s\) \['gain'\]"),
        ("probing", {"probe": False}, {}, None, "probe must be true or false"),
        ("intention", {"probe": "yes"}, {}, None, "probe must be true or false"),
        ("probing", {}, {"impedance": "given"}, None, "must be 'identify'"),
        ("probing", {}, {}, "wrapped", "wraps the env in HumanIntention"),
        ("probing", {}, {}, "no_probe", "set_excitation"),
        ("probing", {}, {}, "surface", "needs an AdmittanceHandle env"),
    ],
)
def test_bad_probing_options_raise_clear_errors(spec, kwargs, wrapper_kwargs, env, match):
    make = {
        None: lambda: gym.make("impenv/AdmittanceHandle-v0"),
        "wrapped": lambda: HumanIntention(gym.make("impenv/AdmittanceHandle-v0")),
        "no_probe": NoProbeHandle,
        "surface": lambda: gym.make("impenv/SurfaceForce-v0"),
    }[env]
    with pytest.raises(PolicyError, match=match):
        build_policy(spec, make(), kwargs, wrapper_kwargs)


def test_a_probing_controller_without_an_identifying_estimator_is_refused():
    with pytest.raises(ValueError, match="needs source="):
        ProbingController(HANDLE)
