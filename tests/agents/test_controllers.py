"""Scripted controllers: closed-form actions, state handling, effort ordering, and layouts."""

import gymnasium as gym
import numpy as np
import pytest

import impenv  # noqa: F401
from agents.controllers import (
    AssistGains,
    HandleModel,
    IntentionController,
    OracleController,
    PassiveController,
    ProbeModel,
    SurfaceForceController,
)
from agents.evaluate import episode_metrics, run_episode
from agents.policies import PolicyError, build_policy
from impenv.contracts import FeatureLayout, observation_layout
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.surface_force import SurfaceForceEnv
from impenv.wrappers.human_intention import HumanIntention

HANDLE = HandleModel(np.array([2.0, 3.0]), np.array([6.0, 4.0]), 20.0, 0.01)


def handle_obs(x, v, e=(0.0, 0.0)):
    """HumanIntention-wrapped AdmittanceHandle observation (14 values)."""
    return np.concatenate([x, v, [0.0, 0.0], e, np.zeros(6)])


def raw_obs(x, v):
    """AdmittanceHandle observation (6 values): what the oracle reads."""
    return np.concatenate([x, v, [0.0, 0.0]])


def test_passive_is_zero_for_single_and_batch():
    pol = PassiveController()
    a, state = pol.predict(np.ones(6))
    assert a.shape == (2,) and a.dtype == np.float32 and np.all(a == 0) and state is None
    a, _ = pol.predict(np.ones((3, 6)))
    assert a.shape == (3, 2) and np.all(a == 0)


def test_oracle_needs_the_hook_then_applies_the_closed_form_law():
    gains = AssistGains(stiffness=100.0, damping=5.0, feedforward=0.5, lookahead=0.0)
    pol = OracleController(HANDLE, gains)
    x, v = np.array([0.01, -0.02]), np.array([0.05, 0.0])
    with pytest.raises(RuntimeError, match="observe_info"):
        pol.predict(raw_obs(x, v))
    xd, vd, ad = np.array([0.012, -0.018]), np.array([0.06, 0.01]), np.array([0.3, -0.2])
    pol.observe_info({"x_d": xd, "xdot_d": vd, "xddot_d": ad})
    a, _ = pol.predict(raw_obs(x, v))
    u = 0.5 * (HANDLE.robot_mass * ad + HANDLE.robot_damping * vd) + 100 * (xd - x) + 5 * (vd - v)
    np.testing.assert_allclose(a, u / 20.0, rtol=1e-6)


def test_intention_recovers_a_constant_desired_velocity():
    gains = AssistGains(
        stiffness=80.0, damping=0.0, feedforward=1.0, lookahead=0.0, velocity_filter=0.02
    )
    pol = IntentionController(HANDLE, gains)
    v, rate, e0 = np.array([0.04, -0.03]), np.array([0.01, 0.02]), np.array([0.002, 0.001])
    for k in range(200):  # the offset grows at `rate`: desired velocity v + rate, after ~0.1 s
        e = e0 + rate * 0.01 * k
        a, _ = pol.predict(handle_obs(v * 0.01 * k, v, e), episode_start=k == 0)
    expected = (HANDLE.robot_damping * (v + rate) + 80.0 * e) / 20.0
    np.testing.assert_allclose(a, expected, rtol=1e-4, atol=1e-6)
    # an episode start forgets the offset's motion: the first action has no d(offset)/dt term
    a0, _ = pol.predict(handle_obs(np.array([0.1, 0.1]), v, e0), episode_start=True)
    np.testing.assert_allclose(a0, (HANDLE.robot_damping * v + 80.0 * e0) / 20.0, rtol=1e-5)


def test_intention_rejects_the_raw_observation():
    with pytest.raises(ValueError, match="HumanIntention"):
        IntentionController(HANDLE).predict(np.zeros(6))


def test_actions_are_clipped_to_the_action_space():
    pol = OracleController(HANDLE, AssistGains(stiffness=1e6))
    pol.observe_info({"x_d": np.ones(2), "xdot_d": np.zeros(2), "xddot_d": np.zeros(2)})
    a, _ = pol.predict(raw_obs(np.zeros(2), np.zeros(2)))
    np.testing.assert_array_equal(a, [1.0, 1.0])


def test_surface_plant_gain_is_pd_spring_in_series_with_the_surface():
    ctrl = SurfaceForceController(ProbeModel(p_gain=200.0, finger_stiffness=700.0))
    kappa_sponge = 260.0 * 700.0 / 960.0  # series stiffness the perception reports
    gains = ctrl.plant_gain(
        np.array([700.0, kappa_sponge, kappa_sponge]), np.array([True, True, False])
    )
    np.testing.assert_allclose(gains, [200.0, 200.0 * 260.0 / 460.0, 200.0], rtol=1e-9)


def _effort(policy_name: str) -> float:
    env = gym.make("impenv/AdmittanceHandle-v0", human="impedance", preset="low")
    policy, env = build_policy(policy_name, env)
    ep = run_episode(env, policy, seed=3, max_steps=400)
    env.close()
    return episode_metrics(ep, env)["human_effort"]


def test_effort_ordering_oracle_intention_passive():
    """4 s (400 steps, 40 % of one path repetition) with the impedance human, `low` preset."""
    passive, intention, oracle = (_effort(p) for p in ("passive", "intention", "oracle"))
    assert oracle < intention < passive


@pytest.mark.parametrize("surface", ["acrylic", "file", "sponge"])
@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_surface_force_regulates_the_normal_force(surface, angle):
    """The six paper cases, 2.5 s each: RMS normal-force error <= 0.1 N once in contact."""
    env = gym.make("impenv/SurfaceForce-v0", surface=surface, angle=angle)
    policy, env = build_policy("surface_force", env)
    ep = run_episode(env, policy, seed=7, max_steps=250)
    m = episode_metrics(ep, env)
    env.close()
    assert m["contact_fraction"] > 0.8
    assert m["normal_force_rms_error"] <= 0.1
    assert abs(m["mean_normal_force"] - 1.0) < 0.05


class PrependBlock(gym.ObservationWrapper):
    """Inserts a constant block ``extra`` in front of the observation and says so in its layout."""

    def __init__(self, env, size=3):
        super().__init__(env)
        base = env.observation_space
        self.size = size
        self.observation_space = gym.spaces.Box(
            np.concatenate([np.full(size, -10.0), base.low]).astype(np.float32),
            np.concatenate([np.full(size, 10.0), base.high]).astype(np.float32),
            dtype=np.float32,
        )
        self.observation_layout = FeatureLayout((("extra", size), *observation_layout(env).blocks))

    def observation(self, obs):
        return np.concatenate([np.full(self.size, 7.0, np.float32), obs]).astype(np.float32)


def _actions(spec, env, steps):
    policy, env = build_policy(spec, env)
    ep = run_episode(env, policy, seed=3, max_steps=steps)
    return np.array(ep.actions), np.array(ep.obs), env


@pytest.mark.parametrize(
    ("env_id", "spec", "kwargs", "block"),
    [
        ("impenv/AdmittanceHandle-v0", "intention", {"human": "impedance"}, "intention_error"),
        ("impenv/AdmittanceHandle-v0", "probing", {"human": "impedance"}, "force"),
        ("impenv/AdmittanceHandle-v0", "oracle", {"human": "two_link"}, "velocity"),
        ("impenv/SurfaceForce-v0", "surface_force", {"surface": "sponge"}, "surface_normal"),
    ],
)
def test_controllers_follow_a_changed_layout(env_id, spec, kwargs, block):
    plain, obs_plain, env_plain = _actions(spec, gym.make(env_id, **kwargs), 120)
    moved, obs_moved, env_moved = _actions(spec, PrependBlock(gym.make(env_id, **kwargs)), 120)
    np.testing.assert_array_equal(moved, plain)  # same actions: the blocks were found by name
    assert np.any(plain != 0)
    # the naive reading at the old fixed position gets another block on the moved layout
    old = observation_layout(env_plain).slice(block)
    new = observation_layout(env_moved).slice(block)
    assert new.start == old.start + 3
    np.testing.assert_array_equal(obs_moved[:, new], obs_plain[:, old])
    assert not np.array_equal(obs_moved[:, old], obs_plain[:, old])


def test_a_controller_rejects_observations_of_another_layout():
    env = PrependBlock(gym.make("impenv/AdmittanceHandle-v0"))
    ctrl = IntentionController(HANDLE)  # the standard layout (14 values)
    with pytest.raises(ValueError, match="expects observations of 14 values"):
        ctrl.predict(np.zeros(17))
    with pytest.raises(ValueError, match=r"blocks \['intention_error'\]"):
        IntentionController.from_env(env)  # no HumanIntention features in this layout
    with pytest.raises(ValueError, match="size 2"):
        OracleController(HANDLE, layout=FeatureLayout((("position", 3), ("velocity", 2))))


def test_intention_reuses_an_existing_human_intention_wrapper():
    env = HumanIntention(gym.make("impenv/AdmittanceHandle-v0"))
    _policy, wrapped = build_policy("intention", env)
    assert wrapped is env
    with pytest.raises(PolicyError, match="already carries"):
        build_policy("intention", env, wrapper_kwargs={"stride": 2})


def test_scripted_policies_check_the_layout_not_the_shape():
    with pytest.raises(PolicyError, match="AdmittanceHandle"):
        build_policy("intention", gym.make("impenv/SurfaceForce-v0"))
    with pytest.raises(PolicyError, match="SurfaceForce"):
        build_policy("surface_force", gym.make("impenv/AdmittanceHandle-v0"))
    with pytest.raises(PolicyError, match="AdmittanceHandle"):
        build_policy("oracle", gym.make("Pendulum-v1"))
    # a moved layout (other shape) is accepted: shapes (6,)/(8,) are no longer the test
    build_policy("oracle", PrependBlock(gym.make("impenv/AdmittanceHandle-v0")))


def test_controller_constants_come_from_the_env(monkeypatch):
    env = gym.make(
        "impenv/AdmittanceHandle-v0",
        config={"max_assist_force": 10.0, "robot_mass": (3.0, 4.0), "robot_damping": 5.0},
    )
    h = HandleModel.from_env(env)
    assert h.max_assist_force == 10.0 and h.robot_damping.tolist() == [5.0, 5.0]
    np.testing.assert_array_equal(h.robot_mass, [3.0, 4.0])
    pr = ProbeModel.from_env(gym.make("impenv/SurfaceForce-v0", config={"p_gain": 150.0}))
    assert pr.p_gain == 150.0
    # the dataclass defaults are the env defaults, not copies: change the env's, they follow
    handle_default = AdmittanceHandleEnv.default_config()
    probe_default = SurfaceForceEnv.default_config()
    monkeypatch.setattr(
        AdmittanceHandleEnv,
        "default_config",
        classmethod(lambda cls: {**handle_default, "max_assist_force": 12.5}),
    )
    monkeypatch.setattr(
        SurfaceForceEnv,
        "default_config",
        classmethod(lambda cls: {**probe_default, "force_setpoint": 2.0}),
    )
    assert HandleModel().max_assist_force == 12.5
    assert ProbeModel().force_setpoint == 2.0
    with pytest.raises(ValueError, match="lacks"):
        HandleModel.from_env(gym.make("Pendulum-v1"))
