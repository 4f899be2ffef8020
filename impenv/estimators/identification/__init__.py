"""Online closed-loop identification of the hand's impedance from a known robot excitation.

:class:`HandImpedanceIdentifier` (instrumental variables on band-passed signals, the excitation
as instrument; recursive, O(1) per sample) returns a :class:`HandImpedance` with symmetric mass,
damping and stiffness matrices and their standard errors (with ``posture=True`` also the
affine fit in the handle position, :class:`PostureImpedance`). Pure numpy/scipy. One job per module:
``identifier`` (the public identifier), ``screening`` (which samples are accumulated),
``filters`` (period differencing, band-pass, instruments), ``moments`` (batch-mean sums),
``solve`` (2SLS and sandwich errors), ``parameters`` (θ layout and the result).
"""

from impenv.estimators.identification.identifier import (
    DEFAULT_LIMITS,
    MAX_PERIOD,
    HandImpedanceIdentifier,
)
from impenv.estimators.identification.parameters import (
    HandImpedance,
    PostureImpedance,
    unvech,
    vech_indices,
)

__all__ = [
    "DEFAULT_LIMITS",
    "MAX_PERIOD",
    "HandImpedance",
    "HandImpedanceIdentifier",
    "PostureImpedance",
    "unvech",
    "vech_indices",
]
