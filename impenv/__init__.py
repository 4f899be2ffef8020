"""impenv: Gymnasium environments and online estimators for physical human-robot interaction.

Importing the package registers the environments with Gymnasium:

- ``impenv/AdmittanceHandle-v0``: a 2-DoF admittance-controlled handle grasped by a simulated
  human (impedance or two-link neuromechanical arm) tracking a latent desired path.
- ``impenv/SlidingProbe-v0``: a PD-driven probe slid over a rigid or soft, horizontal or
  inclined surface with Coulomb friction (the impedance-perception experiment).
- ``impenv/SurfaceForce-v0``: a polishing-style normal-force regulation task on a random surface.
"""

from gymnasium.envs.registration import register

__version__ = "0.1.0"

ENV_IDS = (
    "impenv/AdmittanceHandle-v0",
    "impenv/SlidingProbe-v0",
    "impenv/SurfaceForce-v0",
)

register(
    id="impenv/AdmittanceHandle-v0",
    entry_point="impenv.envs.admittance_handle:AdmittanceHandleEnv",
    vector_entry_point="impenv.envs.batched_handle:BatchedAdmittanceHandleEnv",
    max_episode_steps=2880,  # three repetitions of the paper's 9.6 s path at 100 Hz
    # the scripted intention controller's mean return, measured once with
    # `impenv-eval --env impenv/AdmittanceHandle-v0 --policy intention --episodes 3` (defaults:
    # impedance human, low preset, seeds 0-2: -11.71 ± 0.37); passive scores far below
    reward_threshold=-11.7,
)
register(
    id="impenv/SlidingProbe-v0",
    entry_point="impenv.envs.sliding_probe:SlidingProbeEnv",
    max_episode_steps=650,  # 6.5 s at 10 ms agent steps: hold, 5.5 s semicircular stroke, hold
    # no reward_threshold: a perception task (the reward only scores tracking of the script)
)
register(
    id="impenv/SurfaceForce-v0",
    entry_point="impenv.envs.surface_force:SurfaceForceEnv",
    vector_entry_point="impenv.envs.batched_surface:BatchedSurfaceForceEnv",
    max_episode_steps=500,  # 5 s at 10 ms agent steps
    # the scripted force controller's mean return, measured once with
    # `impenv-eval --env impenv/SurfaceForce-v0 --policy surface_force --episodes 5` (random
    # material and angle, seeds 0-4: -263.6 ± 6.0)
    reward_threshold=-264.0,
)

# Public API, imported lazily (PEP 562) so that ``import impenv.estimators`` stays free of
# pymunk and the wrappers, and ``import impenv`` only registers the environments.
_EXPORTS = {
    "AdmittanceHandleEnv": "impenv.envs.admittance_handle",
    "SlidingProbeEnv": "impenv.envs.sliding_probe",
    "SurfaceForceEnv": "impenv.envs.surface_force",
    "Surface": "impenv.envs.surfaces",
    "IntentionEstimator": "impenv.estimators.gp",
    "ImpedancePerception": "impenv.estimators.perception",
    "SurfaceEstimate": "impenv.estimators.perception",
    "HumanIntention": "impenv.wrappers.human_intention",
    "SurfacePerception": "impenv.wrappers.surface_perception",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'impenv' has no attribute {name!r}")


__all__ = ["ENV_IDS", "__version__", *_EXPORTS]
