"""Physics validity: unstable or allocation-driving parameters are rejected up front; the
issue's reproducers raise ValueError naming the parameter; a diverged state never returns NaN."""

import math
import tracemalloc

import numpy as np
import pytest

from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.config import NonFiniteStateError
from impenv.envs.sensors import ButterworthLowPass
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.envs.surface_force import SurfaceForceEnv
from impenv.envs.surfaces import Surface, series_stiffness


@pytest.mark.parametrize(
    "config,name",
    [
        ({"robot_mass": 0.01}, "robot_mass"),
        ({"robot_damping": 5000.0}, "robot_damping"),
        ({"grasp_stiffness": 1e7}, "grasp_stiffness"),
        ({"grasp_damping": 5e3}, "grasp_damping"),
        ({"physics_dt": 0.01, "agent_dt": 0.01}, "physics_dt"),
        ({"physics_dt": 1e-9}, "physics_dt"),
        ({"agent_dt": 0.5, "physics_dt": 1e-4}, "agent_dt"),
        ({"max_assist_force": 1e300}, "max_assist_force"),
        ({"neural_noise": 1e300}, "neural_noise"),
        ({"w_deviation": float("inf")}, "w_deviation"),
        ({"robot_mass": "heavy"}, "robot_mass"),
    ],
)
def test_handle_rejects_unstable_or_unbounded_config(config, name):
    with pytest.raises(ValueError, match=name):
        AdmittanceHandleEnv(config=config)


def test_unstable_limit_is_stated_in_the_message():
    with pytest.raises(ValueError, match=r"must be < 1 \(limit 1000"):
        AdmittanceHandleEnv(config={"robot_damping": 5000.0})


@pytest.mark.parametrize("human", ["impedance", "two_link"])
def test_default_and_boundary_configs_stay_finite(human):
    # close to (but inside) the limits: long runs stay finite
    env = AdmittanceHandleEnv(human=human, config={"robot_damping": 1500.0, "robot_mass": 2.0})
    env.reset(seed=0)
    for _ in range(300):
        obs, r, *_ = env.step(np.ones(2))
        assert np.all(np.isfinite(obs)) and np.isfinite(r)


@pytest.mark.parametrize(
    "params,name",
    [
        ({"damping": 1e6}, "damping"),
        ({"stiffness": 1e9}, "stiffness"),
        ({"mass": 1e-4}, "mass"),
        ({"mass": 1e6}, "mass"),
        ({"ff_error": 1e300}, "ff_error"),
        ({"noise": 5.0}, "noise"),
    ],
)
def test_reset_rejects_unstable_human_params(params, name):
    env = AdmittanceHandleEnv(human="impedance")
    with pytest.raises(ValueError, match=name):
        env.reset(seed=0, options={"human_params": params})
    with pytest.raises(RuntimeError, match="reset"):  # the failed reset left no episode
        env.step(np.zeros(2))


def test_two_link_rejects_extreme_co_contraction():
    env = AdmittanceHandleEnv(human="two_link")
    with pytest.raises(ValueError, match="human_params"):
        env.reset(seed=0, options={"human_params": {"u_cns": 9e4}})
    with pytest.raises(ValueError, match="u_cns"):
        AdmittanceHandleEnv(human="two_link", config={"u_cns": 1e9})


@pytest.mark.parametrize("cls", [SlidingProbeEnv, SurfaceForceEnv])
@pytest.mark.parametrize(
    "config,name",
    [
        ({"d_gain": 2000.0}, "d_gain"),
        ({"probe_mass": 1e-4}, "probe_mass"),
        ({"p_gain": 2e5}, "p_gain"),
        ({"ripple_cutoff": 2e-5}, "ripple_cutoff"),
        ({"physics_dt": 1e-9}, "physics_dt"),
        ({"filter_order": 10**6}, "filter_order"),
        ({"filter_cutoff": 1e-9}, "filter_cutoff"),
    ],
)
def test_probe_rejects_unstable_or_unbounded_config(cls, config, name):
    with pytest.raises(ValueError, match=name):
        cls(config=config)


def test_construction_allocations_are_bounded():
    """The lowest allowed cutoff and the fastest physics rate allocate far below 1 GiB."""
    tracemalloc.start()
    env = SlidingProbeEnv(config={"ripple_cutoff": 0.1, "physics_dt": 1e-5, "sensor_dt": 2e-3})
    env.reset(seed=0)
    exc = {"kind": "noise", "band": (0.05, 10.0)}
    AdmittanceHandleEnv(config={"physics_dt": 1e-4, "excitation": exc}).reset(seed=0)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 2**30 / 4


@pytest.mark.parametrize(
    "make",
    [lambda: AdmittanceHandleEnv(human="two_link"), lambda: SlidingProbeEnv()],
    ids=["handle", "probe"],
)
def test_non_finite_state_raises_instead_of_returning_nan(make):
    env = make()
    env.reset(seed=0)
    env.step(np.zeros(2))
    body = env._handle if isinstance(env, AdmittanceHandleEnv) else env._body
    body.velocity = (float("nan"), 0.0)  # a corrupted state, as a diverging integrator leaves
    with pytest.raises(NonFiniteStateError, match="diverged"):
        env.step(np.zeros(2))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    assert issubclass(NonFiniteStateError, ValueError)


def _reset_with(human: str, params: dict) -> None:
    AdmittanceHandleEnv(human=human).reset(seed=0, options={"human_params": params})


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (
            lambda: ButterworthLowPass(4, 250.0, 500.0),
            r"cutoff_hz must be in \(0, 250\) Hz \(below the Nyquist frequency\), got 250.0",
        ),
        (
            lambda: AdmittanceHandleEnv(config={"excitation": {"band": (2.0, 600.0)}}),
            r"excitation\['band'\] must be a pair \(low, high\) with 0.05 <= low < high < 500 Hz"
            r" \(the physics Nyquist frequency\), got \(2.0, 600.0\)",
        ),
        (
            lambda: _reset_with("impedance", {"mass": 200.0}),
            r"human_params\['mass'\] must be in \(0, 100\] kg, got array\(\[200., 200.\]\)",
        ),
        (
            lambda: _reset_with("impedance", {"ff_error": (0.0, 2.0)}),
            r"human_params\['ff_error'\] must be in \[-1, 1\], got array\(\[0., 2.\]\)",
        ),
        (
            lambda: _reset_with("two_link", {"u_cns": -1.0}),
            r"human_params\['u_cns'\] must be finite and >= 0, got -1.0",
        ),
        (lambda: Surface(friction=-1.0), r"friction must be finite and >= 0, got -1.0"),
        (
            lambda: Surface(friction=0.1, stiffness=math.nan),
            r"stiffness must be finite and > 0 N/m \(or None or inf for rigid\), got nan",
        ),
        (
            lambda: series_stiffness(0.0, 1.0),
            r"k_a must be finite and > 0 N/m \(or inf for rigid\), got 0.0",
        ),
        (lambda: SlidingProbeEnv(angle=90.0), r"angle must be in \(-90, 90\) deg, got 90.0"),
        (
            lambda: AdmittanceHandleEnv(config={"robot_mass": (1.0, -1.0)}),
            r"robot_mass must be in \(0, 1000\], got \(1.0, -1.0\)",
        ),
        (
            lambda: SlidingProbeEnv(config={"filter_order": 2.0}),
            r"filter_order must be an integer in \[1, 8\], got 2.0",
        ),
    ],
)
def test_messages_name_the_parameter_the_range_and_the_value(build, message):
    """The envs' scalar checks are the shared ones (impenv._checks): one message style."""
    with pytest.raises(ValueError, match=f"^{message}$"):
        build()
