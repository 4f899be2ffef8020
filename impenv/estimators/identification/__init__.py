"""Online closed-loop identification of the hand's impedance from a known robot excitation.

:class:`HandImpedanceIdentifier` (instrumental variables on band-passed signals, the excitation
as instrument; recursive, O(1) per sample) returns a :class:`HandImpedance` with symmetric mass,
damping and stiffness matrices and their standard errors. Pure numpy/scipy.
"""

from impenv.estimators.identification.identifier import (
    DEFAULT_LIMITS,
    HandImpedance,
    HandImpedanceIdentifier,
    vech_indices,
)

__all__ = ["DEFAULT_LIMITS", "HandImpedance", "HandImpedanceIdentifier", "vech_indices"]
