"""Episode bookkeeping of the batched handle under Gymnasium 1.x's autoreset modes, and the
vector info's masks.

``NEXT_STEP``: the step after a sub-env's episode ended resets it (its action is ignored, its
reward is 0). ``SAME_STEP``: the sub-env is reset within the step that ended it, the last
observation and info go to ``info["final_obs"]`` / ``info["final_info"]``. ``DISABLED``: the
caller resets ended sub-envs with ``reset(options={"reset_mask": mask})``. Episodes are
truncated after ``max_episode_steps`` steps and never terminate.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from impenv._checks import check_choice, check_int


def autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """The :class:`AutoresetMode` named by ``mode`` (a member, its value or its name)."""
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if mode in (m.value, m.name):
            return m
    raise ValueError(
        f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, got {mode!r}"
    )


class Episodes:
    """Step counts and pending autoresets of ``num_envs`` sub-envs."""

    def __init__(
        self, num_envs: int, mode: AutoresetMode | str, max_episode_steps: int | None
    ) -> None:
        self.num_envs = num_envs = check_int("num_envs", num_envs, 1)
        self.mode = autoreset_mode(mode)
        self.max_episode_steps = (
            None
            if max_episode_steps is None
            else check_int("max_episode_steps", max_episode_steps, 1)
        )
        self.pending = np.zeros(num_envs, dtype=bool)  # ended, reset at the next step
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self._everyone = np.arange(num_envs)

    def restart(self, idx: np.ndarray) -> None:
        """Sub-envs ``idx`` were reset."""
        self.pending[idx] = False
        self.steps[idx] = 0

    def begin_step(self) -> tuple[np.ndarray, np.ndarray]:
        """The sub-envs this step resets (NEXT_STEP) and those it advances, index arrays."""
        if self.mode == AutoresetMode.DISABLED and self.pending.any():
            raise RuntimeError(
                "sub-envs "
                f"{np.flatnonzero(self.pending).tolist()} ended their episode: reset them "
                "with reset(options={'reset_mask': mask}) (autoreset_mode DISABLED)"
            )
        if self.mode != AutoresetMode.NEXT_STEP or not self.pending.any():
            return np.empty(0, dtype=np.intp), self._everyone
        return np.flatnonzero(self.pending), np.flatnonzero(~self.pending)

    def end_step(self, active: np.ndarray) -> np.ndarray:
        """Count a step of the ``active`` sub-envs; which episodes it ended (bool (N,))."""
        N, limit = self.num_envs, self.max_episode_steps
        if active.size == N:
            self.steps += 1
            return self.steps >= limit if limit is not None else np.zeros(N, dtype=bool)
        self.steps[active] += 1
        done = np.zeros(N, dtype=bool)
        if limit is not None:
            done[active] = self.steps[active] >= limit
        return done


def remask(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """``info`` with a mask ``_key`` for every key, recursively: a copy of ``mask``, or
    ``mask`` itself when it is read-only (the all-true mask shared by the keys of a step)."""
    out: dict[str, Any] = {}
    shared = not mask.flags.writeable
    for key, value in info.items():
        if key.startswith("_"):
            continue
        out[key] = remask(value, mask) if isinstance(value, dict) else value
        out[f"_{key}"] = mask if shared else mask.copy()
    return out


def add_final(
    info: dict[str, Any], final_obs: np.ndarray, final_info: dict[str, Any], done: np.ndarray
) -> None:
    """SAME_STEP: put the ended episodes' last observations (object array) and infos into
    ``info["final_obs"]`` / ``info["final_info"]`` with their masks."""
    fo = np.full(len(done), None, dtype=object)
    for i in np.flatnonzero(done):
        fo[i] = final_obs[i]
    info["final_obs"], info["_final_obs"] = fo, done.copy()
    info["final_info"] = remask(final_info, done)
    info["_final_info"] = done.copy()


class AutoresetStep:
    """``step()`` of a batched env under the autoreset modes of the module docstring.

    Subclasses set ``episodes`` (:class:`Episodes`), ``autoreset_mode``, ``num_envs`` and the
    spaces with :meth:`_setup_vector`, keep ``_started`` and provide ``_simulate(actions,
    active) -> raw`` (one agent step of the ``active`` sub-envs into the raw step arrays),
    ``_autoreset(idx, raw)`` (reset sub-envs ``idx`` unseeded, their reset sample written into
    ``raw``) and ``_observe(raw) -> (obs, reward, info)``.
    """

    episodes: Episodes
    autoreset_mode: AutoresetMode
    num_envs: int
    _started: bool

    def _setup_vector(
        self,
        make_single: Callable[[], Any],
        num_envs: int,
        render_mode: str | None,
        max_episode_steps: int | None,
        autoreset_mode: AutoresetMode | str,
    ) -> int:
        """Check the vector arguments, build the single env (``make_single()``, which validates
        the env's own arguments and config) and take its config, spaces (batched) and layout;
        returns the number of sub-envs."""
        self.episodes = Episodes(num_envs, autoreset_mode, max_episode_steps)
        check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        self.single = single = make_single()
        self.config = single.config
        self.num_envs = N = self.episodes.num_envs
        self.render_mode = render_mode
        self.max_episode_steps = self.episodes.max_episode_steps
        self.autoreset_mode = self.episodes.mode
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(single.observation_space, N)
        self.action_space = batch_space(single.action_space, N)
        self.observation_layout = single.observation_layout
        return N

    def _reset_request(
        self, seed: Any, options: dict[str, Any] | None
    ) -> tuple[np.ndarray, np.ndarray, list[int | None], dict[str, Any]]:
        """The mask and indices of the sub-envs a ``reset(seed=, options=)`` resets
        (``options["reset_mask"]``, else all), their seeds (:func:`~.randomness.seed_list`)
        and the other options. An integer seed also seeds the vector env's own ``np_random``."""
        from gymnasium.utils import seeding

        from impenv.envs.batched_handle.randomness import seed_list

        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        seeds = seed_list(seed, self.num_envs)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_):
                raise TypeError("options['reset_mask'] must be a numpy bool array")
            if mask.shape != (self.num_envs,) or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must have shape ({self.num_envs},) and a True entry"
                )
            if not self._started:
                raise RuntimeError("call reset() without reset_mask first")
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        idx = np.flatnonzero(mask)
        return mask, idx, [seeds[i] for i in idx], options

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        from impenv.envs.config import check_action

        if not self._started:
            raise RuntimeError("call reset() before step()")
        N = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (N, 2):
            raise ValueError(f"actions must have shape ({N}, 2), got {a.shape}")
        a = check_action(a, (N, 2))
        resetting, active = self.episodes.begin_step()
        raw = self._simulate(a, active)
        done = self.episodes.end_step(active)
        truncated = done.copy()
        terminated = np.zeros(N, dtype=bool)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            if resetting.size:
                self._autoreset(resetting, raw)
                self.episodes.restart(resetting)
            obs, reward, info = self._observe(raw)
            reward[resetting] = 0.0
            self.episodes.pending = done
        elif self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final_obs, reward, final_info = self._observe(raw)
            d_idx = np.flatnonzero(done)
            self._autoreset(d_idx, raw)
            self.episodes.restart(d_idx)
            obs, _, info = self._observe(raw)
            add_final(info, final_obs, final_info, done)
        else:
            obs, reward, info = self._observe(raw)
            self.episodes.pending = done
        return obs, reward, terminated, truncated, info

    def _simulate(self, actions: np.ndarray, active: np.ndarray) -> dict[str, Any]:
        raise NotImplementedError

    def _autoreset(self, idx: np.ndarray, raw: dict[str, Any]) -> None:
        raise NotImplementedError

    def _observe(self, raw: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        raise NotImplementedError
