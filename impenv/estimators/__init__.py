"""Online estimators in pure numpy/scipy (no gymnasium, no pymunk).

- ``gp``: the impedance-based Gaussian process of the human's intention (desired trajectory).
- ``perception``: impedance perception of a surface's normal, stiffness and friction.
- ``identification``: online closed-loop identification of the hand's impedance from a known
  robot excitation.
"""
