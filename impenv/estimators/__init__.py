"""Online estimators in pure numpy/scipy (no gymnasium, no pymunk): ``gp`` and ``perception``."""
