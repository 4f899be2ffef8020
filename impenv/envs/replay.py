"""Faithful copies of an env mid-episode: rebuild from the constructor and replay the episode.

pymunk 7 pickles bodies and spaces, but not the constraint solver's warm-start impulses, so a
two-link arm restored from a pickled space drifts from the original after a few steps. The
envs are deterministic given the generator state at the start of the episode and the actions,
so :class:`EpisodeReplay` stores exactly that: the constructor arguments (``EzPickle``), the
``np_random`` state right after ``reset`` seeded it, the reset options and the clipped actions
since. ``pickle``/``copy.deepcopy`` rebuild the env and replay the episode, which continues
bit-identically to the original; the cost of a copy grows with the episode length (one
simulated step per recorded action). Only the constructor arguments and arrays are stored, no
pymunk or pygame object.

An env using the mixin splits its API into ``reset`` = ``super().reset(seed)`` +
:meth:`_record_reset` + ``_start_episode(options)`` and ``step`` = action check +
:meth:`_record_action` + ``_advance(action)``; the replay calls the two underscored methods.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from gymnasium.utils import EzPickle


class EpisodeReplay(EzPickle):
    """Mixin giving an env faithful ``pickle``/``deepcopy`` by replay (see the module)."""

    _episode: tuple[dict, int | None, dict, list[np.ndarray]] | None = None

    def _record_reset(self, options: dict[str, Any]) -> None:
        """Call right after ``super().reset(seed=...)``: remember the generator state."""
        state = copy.deepcopy(self.np_random.bit_generator.state)
        self._episode = (state, self._np_random_seed, copy.deepcopy(options), [])

    def _record_action(self, action: np.ndarray) -> None:
        """Call with the validated (clipped, float64) action before simulating it."""
        self._episode[3].append(action.copy())  # type: ignore[index]

    def _start_episode(self, options: dict[str, Any]) -> Any:
        raise NotImplementedError

    def _advance(self, action: np.ndarray) -> Any:
        raise NotImplementedError

    def __getstate__(self) -> dict[str, Any]:
        state = EzPickle.__getstate__(self)
        state["_episode"] = self._episode
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        episode = state.pop("_episode", None)
        EzPickle.__setstate__(self, state)
        if episode is None:
            return
        rng_state, seed, options, actions = episode
        bit_generator = getattr(np.random, rng_state["bit_generator"])()
        bit_generator.state = rng_state
        self._np_random = np.random.Generator(bit_generator)
        self._np_random_seed = seed
        self._episode = (copy.deepcopy(rng_state), seed, options, [])
        self._start_episode(copy.deepcopy(options))
        for action in actions:
            self._record_action(action)
            self._advance(action)
