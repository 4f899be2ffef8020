"""Simulated humans that grasp the AdmittanceHandle: a hand-impedance model and a two-link arm.

Both humans track a latent desired trajectory ``x_d(t)`` (a
:class:`~impenv.envs.paths.PeriodicPath`) and own pymunk bodies added to the env's space.
The env couples the human's hand point to the handle by a stiff grasp spring-damper and
*reads* the interaction force from that coupling (F/T-sensor-like); no human computes
``u_int`` itself.

One module per job:

- :mod:`.protocol`: the :class:`Human` base class, the env-human protocol (the env holds one
  human and never branches on its name), and the stability rates of the grasped handle.
- :mod:`.common`: what both humans share: config keys, parameter draws and checks, the
  signal-dependent neural noise.
- :mod:`.impedance`: :class:`ImpedanceHuman`, a hand mass with Table I impedance.
- :mod:`.arm_model`: the two-link arm's constants, muscles, kinematics and inverse dynamics
  (numpy, vectorised).
- :mod:`.two_link`: :class:`TwoLinkArmHuman`, the arm as pymunk bodies and joints.
- :mod:`.no_human`: :class:`NoHuman`, no grasp (admittance tests).
- :mod:`.registry`: :data:`HUMANS` (``human=`` name → class) and :data:`PRESETS`.

A new human is one :class:`Human` subclass plus one line in :data:`HUMANS`.

Sign conventions (shared with the env): positions in the handle's workspace frame (m, origin at
the workspace centre); ``e = x_d - x``; forces in N; joint angles counter-clockwise (rad).
"""

from impenv.envs.humans.arm_model import (
    ARM_COM,
    ARM_DAMPING_RATIO,
    ARM_INERTIAS,
    ARM_K0,
    ARM_K1_RATIO,
    ARM_LENGTHS,
    ARM_MASSES,
    ARM_SHOULDER,
    ARM_U_CNS,
    MOMENT_ARMS,
)
from impenv.envs.humans.common import MAX_FF_ERROR, MAX_NOISE, SHARED_CONFIG
from impenv.envs.humans.impedance import IMPEDANCE_HAND_MASS, TABLE_I, ImpedanceHuman
from impenv.envs.humans.no_human import NoHuman
from impenv.envs.humans.protocol import Human, check_param_keys, coupled_rates
from impenv.envs.humans.registry import HUMANS, PRESETS
from impenv.envs.humans.two_link import TwoLinkArmHuman

__all__ = [
    "ARM_COM",
    "ARM_DAMPING_RATIO",
    "ARM_INERTIAS",
    "ARM_K0",
    "ARM_K1_RATIO",
    "ARM_LENGTHS",
    "ARM_MASSES",
    "ARM_SHOULDER",
    "ARM_U_CNS",
    "HUMANS",
    "IMPEDANCE_HAND_MASS",
    "MAX_FF_ERROR",
    "MAX_NOISE",
    "MOMENT_ARMS",
    "PRESETS",
    "SHARED_CONFIG",
    "TABLE_I",
    "Human",
    "ImpedanceHuman",
    "NoHuman",
    "TwoLinkArmHuman",
    "check_param_keys",
    "coupled_rates",
]
