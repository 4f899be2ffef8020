"""Sub-env generators of the batched handle, each drawing what the single env's ``np_random``
draws, in the same order.

Step noise (the humans' neural noise and the F/T sensor noise, four standard normal draws per
physics step) is drawn :data:`NOISE_CHUNK` agent steps ahead per sub-env (fewer numpy calls);
the generator's state at a chunk's start is kept, so that a reset rewinds the generator to
exactly the draws used. When something else draws from the same generator during a step (the
"noise" excitation), the step noise is drawn step by step instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium.utils import seeding

NOISE_CHUNK = 64  # agent steps of step noise drawn at once per sub-env
_DRAWS = 4  # standard normal draws per physics step: 2 neural noise, 2 sensor noise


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
    """The generators of ``num_envs`` sub-envs and their step noise for agent steps of
    ``n_sub`` physics steps (drawn step by step if ``per_step``, see the module docstring)."""

    def __init__(self, num_envs: int, n_sub: int, per_step: bool) -> None:
        self.num_envs, self.n_sub = num_envs, n_sub
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self.seeds: list[int | None] = [None] * num_envs
        self._chunk_len = n_sub * (1 if per_step else NOISE_CHUNK)
        self._noise = np.zeros((num_envs, self._chunk_len, _DRAWS))
        self._pos = np.full(num_envs, self._chunk_len, dtype=np.int64)
        self._state: list[dict | None] = [None] * num_envs

    def generator(self, i: int, seed: int | None) -> np.random.Generator:
        """Sub-env ``i``'s generator at an episode start, positioned where the single env's
        would be: a new one for a seed (or the first reset), else the old one rewound past
        the unused pre-drawn step noise."""
        if seed is not None or self.rngs[i] is None:
            self.rngs[i], self.seeds[i] = seeding.np_random(seed)
        elif self._state[i] is not None:
            rng = self.rngs[i]
            rng.bit_generator.state = self._state[i]
            if self._pos[i]:
                rng.standard_normal((int(self._pos[i]), _DRAWS))  # the draws actually used
        self._state[i] = None
        self._pos[i] = self._chunk_len
        return self.rngs[i]

    def step_noise(self, active: np.ndarray) -> np.ndarray:
        """The (N, n_sub, 4) standard normal draws of this step for the ``active`` sub-envs
        (zeros for the others), each from its generator in the single env's order."""
        N, n = self.num_envs, self.n_sub
        if self._chunk_len == n:  # drawn step by step
            rnd = np.zeros((N, n, _DRAWS))
            for i in active:
                self.rngs[i].standard_normal(out=rnd[i])
            return rnd
        pos, buf = self._pos, self._noise
        for i in active[pos[active] + n > self._chunk_len]:
            rng = self.rngs[i]
            self._state[i] = rng.bit_generator.state
            rng.standard_normal(out=buf[i])
            pos[i] = 0
        if active.size == N and np.all(pos == pos[0]):
            p = int(pos[0])
            rnd = buf[:, p : p + n]
        else:
            rnd = np.zeros((N, n, _DRAWS))
            rnd[active] = buf[active[:, None], pos[active, None] + np.arange(n)]
        pos[active] += n
        return rnd
