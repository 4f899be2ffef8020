"""stable-baselines3 on the batched AdmittanceHandle: a ``VecEnv`` adapter and its factory.

:func:`make_training_vec_env` builds what ``impenv-train --vector batched`` trains on: the env's
Gymnasium vector entry point (``gym.make_vec(..., vectorization_mode="vector_entry_point")``,
one process, N sub-envs stepped together) with the batched estimator wrappers, behind
:class:`SB3VecEnv` and SB3's ``VecMonitor`` (episode returns and lengths in ``info["episode"]``).

SB3 resets a finished sub-env within the step that ended it and reports the last observation
in ``info["terminal_observation"]`` (``"TimeLimit.truncated"`` for a time limit), which is
Gymnasium's ``SAME_STEP`` autoreset: the adapter asks the vector env for that mode.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from agents.policies import WRAPPERS, PolicyError

__all__ = ["BATCHED_WRAPPERS", "SB3VecEnv", "make_batched_vec_env", "make_training_vec_env"]

#: Wrapper name (as in ``agents.policies.WRAPPERS``) -> (module, class) of its batched version.
BATCHED_WRAPPERS: dict[str, tuple[str, str]] = {
    "intention": ("impenv.wrappers.batched", "BatchedHumanIntention"),
}


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a Gymnasium ``VectorEnv`` with ``SAME_STEP`` autoreset.

    ``step_wait`` returns SB3's (obs, rewards, dones, infos): ``dones = terminated |
    truncated``; ``infos`` is a list of per-sub-env dicts holding ``terminal_observation`` and
    ``TimeLimit.truncated`` for the sub-envs that finished (only those keys: the vector info
    stays available as :attr:`vector_info`). ``seed(s)`` seeds sub-env ``i`` with ``s + i`` at
    the next reset, as SB3's own vector envs do.
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a vector env with SAME_STEP autoreset, got {mode!r}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.render_mode = getattr(venv, "render_mode", None)
        self.vector_info: dict[str, Any] = {}
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if any(self._options) else None
        if any(o != self._options[0] for o in self._options):
            raise ValueError("SB3VecEnv applies one set of reset options to every sub-env")
        obs, info = self.venv.reset(seed=seeds, options=options)
        self.vector_info = info
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        if self._actions is None:
            raise RuntimeError("step_async must be called before step_wait")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        self.vector_info = info
        dones = np.logical_or(terminated, truncated)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = info.get("final_obs")
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(reward, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.venv.render()] + [None] * (self.num_envs - 1)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The vector env's attribute, once per requested sub-env (they share one object)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError("the sub-envs of a batched vector env share their attributes")

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        raise AttributeError(f"a batched vector env has no per-sub-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def make_batched_vec_env(
    env_id: str,
    n_envs: int,
    env_kwargs: Mapping[str, Any] | None = None,
    wrappers: Sequence[Mapping[str, Any]] = (),
    autoreset_mode: AutoresetMode = AutoresetMode.NEXT_STEP,
) -> gym.vector.VectorEnv:
    """``gym.make_vec`` through the env's vector entry point, wrapped by the batched versions
    of ``wrappers`` (``[{"name": "intention", "kwargs": {...}}]``, as ``apply_wrappers``)."""
    import importlib

    spec = gym.spec(env_id)
    if spec.vector_entry_point is None:
        raise PolicyError(
            f"{env_id} has no batched vector env (vector_entry_point); use the subprocess "
            "vector env (impenv-train --vector subprocess)"
        )
    kwargs = dict(env_kwargs or {})
    venv = gym.make_vec(
        env_id,
        num_envs=n_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=autoreset_mode,
        **kwargs,
    )
    for item in wrappers:
        name = item["name"]
        if name not in BATCHED_WRAPPERS:
            known = sorted(WRAPPERS)
            raise PolicyError(
                f"wrapper {name!r} has no batched version for {env_id} (batched: "
                f"{sorted(BATCHED_WRAPPERS)}; known wrappers: {known})"
            )
        module, cls = BATCHED_WRAPPERS[name]
        venv = getattr(importlib.import_module(module), cls)(venv, **dict(item.get("kwargs", {})))
    return venv


def make_training_vec_env(
    env_id: str,
    n_envs: int,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
    wrappers: Sequence[Mapping[str, Any]] = (),
) -> VecEnv:
    """The batched training env: ``n_envs`` sub-envs in one process behind an SB3 ``VecEnv``
    (with ``VecMonitor``); sub-env ``i`` is seeded ``seed + i`` at the first reset.

    ``env_kwargs`` go to the env (``max_episode_steps`` included); ``wrappers`` as
    :func:`agents.policies.apply_wrappers` takes them (``intention`` has a batched version).
    Raises ``PolicyError`` (a ``ValueError``) for an env without a vector entry point or a
    wrapper without a batched version.
    """
    if isinstance(n_envs, bool) or not (isinstance(n_envs, int | np.integer) and n_envs >= 1):
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    venv = make_batched_vec_env(
        env_id, int(n_envs), env_kwargs, wrappers, autoreset_mode=AutoresetMode.SAME_STEP
    )
    vec = VecMonitor(SB3VecEnv(venv))
    vec.seed(int(seed))
    return vec
