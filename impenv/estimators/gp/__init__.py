"""Impedance-based Gaussian processes for the human's interaction force and intention.

Medina, Endo & Hirche, "Impedance-based Gaussian Processes for Predicting Human Behavior during
Physical Interaction" (sections III–V), with the errata of ``shared/papers/NOTES.md``.

- :mod:`~impenv.estimators.gp.inputs`: kinematic inputs (``GPInputs``) and θ(t) paths.
- :mod:`~impenv.estimators.gp.kernels`: SE kernel (ARD) and its time derivatives through θ(t).
- :mod:`~impenv.estimators.gp.impedance`: the impedance model's mean, covariance and
  cross-covariance with the desired trajectory x_d (one output axis per model).
- :mod:`~impenv.estimators.gp.naive`: the naive GP(0, SE) baseline on ξ = [x, ẋ].
- :mod:`~impenv.estimators.gp.regression`: exact GP and the x_d posterior (eq. 17 corrected).
- :mod:`~impenv.estimators.gp.learning`: hyperparameters by the log marginal likelihood.
- :mod:`~impenv.estimators.gp.metrics`: SMSE and MSLL (Rasmussen & Williams §2.5).
- :mod:`~impenv.estimators.gp.sparse`: local sparse online GPs (KRLS-T on fixed inducing inputs).
- :mod:`~impenv.estimators.gp.excited`: the excitation-response split and the impedance source
  (given or identified) with the impedance-scale mixture of the x_d variance.
- :mod:`~impenv.estimators.gp.modelset`: the per-axis models and their GPs.
- :mod:`~impenv.estimators.gp.stream`: the estimator's sample pipeline (screening, split, rows).
- :mod:`~impenv.estimators.gp.validation`: the GP's own checks (impedance priors, model axes,
  hyperpriors, sample limits); the generic ones are :mod:`impenv.estimators._validation`.
- :mod:`~impenv.estimators.gp.estimator`: the :class:`IntentionEstimator` facade.
"""

from impenv.estimators.gp.estimator import AxisParameters, IntentionEstimator
from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.inputs import GPInputs, ThetaPath, theta_path
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.learning import fit_impedance_hyperparameters
from impenv.estimators.gp.metrics import msll, smse
from impenv.estimators.gp.naive import NaiveModel
from impenv.estimators.gp.regression import ExactGP
from impenv.estimators.gp.sparse import LocalSparseGP, make_local_grid

__all__ = [
    "AxisParameters",
    "ExactGP",
    "GPInputs",
    "ImpedanceModel",
    "IntentionEstimator",
    "LocalSparseGP",
    "NaiveModel",
    "SquaredExponential",
    "ThetaPath",
    "fit_impedance_hyperparameters",
    "make_local_grid",
    "msll",
    "smse",
    "theta_path",
]
