"""Sub-env generators of the batched SurfaceForce, each drawing what the single env's
``np_random`` draws, in the same order.

A SurfaceForce step draws the actuator ripple's white noise (2 per physics step) and then the
force sensor's noise (2 per sensor sample) from the env's generator, a fixed number of standard
normal draws per agent step. They are drawn :data:`NOISE_CHUNK` agent steps ahead per sub-env
(one numpy call per sub-env per chunk); the generator's state at a chunk's start is kept, so
that a reset rewinds the generator to exactly the draws used before the reset draws its episode.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding

NOISE_CHUNK = 64  # agent steps of step noise drawn at once per sub-env


class StepNormals:
    """The generators of ``num_envs`` sub-envs and their ``draws`` standard normal draws per
    agent step (``draws`` may be 0: no step noise)."""

    def __init__(self, num_envs: int, draws: int, chunk: int = NOISE_CHUNK) -> None:
        self.num_envs, self.draws, self.chunk = num_envs, int(draws), int(chunk)
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self._buf = np.zeros((num_envs, self.chunk, self.draws))
        self._pos = np.full(num_envs, self.chunk, dtype=np.int64)  # next unused row per sub-env
        self._state: list[dict | None] = [None] * num_envs  # generator state at the chunk start

    def generator(self, i: int, seed: int | None) -> np.random.Generator:
        """Sub-env ``i``'s generator at an episode start, positioned where the single env's
        would be: a new one for a seed (or the first reset), else the old one rewound past the
        unused pre-drawn step noise."""
        if seed is not None or self.rngs[i] is None:
            self.rngs[i], _ = seeding.np_random(seed)
        elif self._state[i] is not None:
            rng = self.rngs[i]
            rng.bit_generator.state = self._state[i]
            if self._pos[i]:
                rng.standard_normal((int(self._pos[i]), self.draws))  # the draws actually used
        self._state[i] = None
        self._pos[i] = self.chunk
        return self.rngs[i]

    def step(self, active: np.ndarray) -> np.ndarray:
        """This agent step's (N, draws) standard normal draws of the ``active`` sub-envs (index
        array; zeros for the others), each row from its sub-env's generator in order."""
        N, pos, buf = self.num_envs, self._pos, self._buf
        if self.draws == 0:
            return np.zeros((N, 0))
        for i in active[pos[active] >= self.chunk]:
            rng = self.rngs[i]
            self._state[i] = rng.bit_generator.state
            rng.standard_normal(out=buf[i])
            pos[i] = 0
        if active.size == N and np.all(pos == pos[0]):
            out = buf[:, int(pos[0])].copy()
        else:
            out = np.zeros((N, self.draws))
            out[active] = buf[active, pos[active]]
        pos[active] += 1
        return out
