"""Gymnasium observation wrappers that append estimator outputs to observations."""
