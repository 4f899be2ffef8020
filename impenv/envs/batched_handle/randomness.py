"""Sub-env generators of the batched handle, each drawing what the single env's ``np_random``
draws, in the same order.

Step noise (for the handle: the humans' neural noise and the F/T sensor noise, four standard
normal draws per physics step; for SurfaceForce: the ripple's and the sensor's draws) is drawn
:data:`NOISE_CHUNK` agent steps ahead per sub-env (fewer numpy calls); the generator's state at
a chunk's start is kept, so that a reset rewinds the generator to exactly the draws used. When
something else draws from the same generator during a step (the "noise" excitation), the step
noise is drawn step by step instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium.utils import seeding

NOISE_CHUNK = 64  # agent steps of step noise drawn at once per sub-env
DRAWS_PER_PHYSICS_STEP = 4  # standard normal draws: 2 neural noise, 2 sensor noise


def seed_list(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    """One seed per sub-env: ``s + i`` for an integer ``s`` (as Gymnasium's vector envs),
    the entries of a list of ``num_envs`` seeds, or all ``None``."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"seed list must have num_envs={num_envs} entries, got {len(seeds)}")
    return [None if s is None else int(s) for s in seeds]


class SubEnvRandom:
    """The generators of ``num_envs`` sub-envs and their standard normal step noise, ``shape``
    draws per agent step, pre-drawn ``chunk`` agent steps ahead (``chunk=1``: drawn each step,
    for when something else draws from the same generator during the step; see the module
    docstring)."""

    def __init__(self, num_envs: int, shape: tuple[int, ...], chunk: int = NOISE_CHUNK) -> None:
        self.num_envs, self.shape, self.chunk = num_envs, tuple(shape), int(chunk)
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self._buf = np.zeros((num_envs, self.chunk, *self.shape))
        self._pos = np.full(num_envs, self.chunk, dtype=np.int64)  # next unused agent step
        self._state: list[dict | None] = [None] * num_envs  # generator state at the chunk start

    def generator(self, i: int, seed: int | None) -> np.random.Generator:
        """Sub-env ``i``'s generator at an episode start, positioned where the single env's
        would be: a new one for a seed (or the first reset), else the old one rewound past
        the unused pre-drawn step noise."""
        if seed is not None or self.rngs[i] is None:
            self.rngs[i], _ = seeding.np_random(seed)
        elif self._state[i] is not None:
            rng = self.rngs[i]
            rng.bit_generator.state = self._state[i]
            if self._pos[i]:
                rng.standard_normal((int(self._pos[i]), *self.shape))  # the draws actually used
        self._state[i] = None
        self._pos[i] = self.chunk
        return self.rngs[i]

    def step(self, active: np.ndarray) -> np.ndarray:
        """This agent step's (N, *shape) draws for the ``active`` sub-envs (index array; zeros
        for the others), each from its sub-env's generator in the single env's order."""
        N, pos, buf = self.num_envs, self._pos, self._buf
        for i in active[pos[active] >= self.chunk]:
            rng = self.rngs[i]
            # with chunk=1 every draw is used at once: nothing to rewind, and later draws of
            # the same step (the noise excitation) must not be undone by a reset
            self._state[i] = rng.bit_generator.state if self.chunk > 1 else None
            rng.standard_normal(out=buf[i])
            pos[i] = 0
        if active.size == N and np.all(pos == pos[0]):
            out = buf[:, int(pos[0])].copy()
        else:
            out = np.zeros((N, *self.shape))
            out[active] = buf[active, pos[active]]
        pos[active] += 1
        return out
