"""Batched AdmittanceHandle: N handles stepped together as one ``gymnasium.vector.VectorEnv``.

``gym.make_vec("impenv/AdmittanceHandle-v0", num_envs=N, vectorization_mode="vector_entry_point",
**kwargs)`` builds :class:`BatchedAdmittanceHandleEnv`. Sub-env ``i`` reproduces
:class:`~impenv.envs.admittance_handle.AdmittanceHandleEnv` with the same arguments (to float
rounding): same physics, human, path, sensor noise, reward and ``info``.

One module per job:

- :mod:`.env`: the vector env (spaces, reset, step, observations, rewards, info, rendering).
- :mod:`.physics`: the N handles' admittance dynamics, workspace limits and grasp coupling,
  integrated in numpy with pymunk's own update order for a body without constraints or
  collisions (bit-identical to ``pymunk.Space.step`` for such a body).
- :mod:`.humans`: the humans as batched state, one class per human of the single env (the
  impedance hand in numpy; the two-link arms as pymunk bodies, all N in one ``pymunk.Space``,
  written and read in one call per physics step through :mod:`pymunk.batch`).
- :mod:`.randomness`: per-sub-env generators and their step noise.
- :mod:`.autoreset`: episode lengths, the autoreset modes and the vector info's masks.
- :mod:`.path_table`: the desired path (and the human's references) tabulated in chunks.

Randomness. Sub-env ``i`` owns a generator that draws exactly what the single env's
``np_random`` draws, in the same order (its step noise is drawn a chunk of steps ahead and the
generator rewound at a reset to the draws actually used); ``reset(seed=s)`` seeds sub-env ``i``
with ``s + i`` (as Gymnasium's own vector envs do), a list gives one seed per sub-env. The
config's ``excitation`` is supported (one excitation signal per sub-env).

Autoreset (``metadata["autoreset_mode"]``, Gymnasium 1.x): ``NEXT_STEP`` (default: the step
after a sub-env's episode ended resets it, returning its reset observation, reward 0 and its
reset info, and ignores its action), ``SAME_STEP`` (the sub-env is reset within the step that
ended it; ``info["final_obs"]`` (object array) and ``info["final_info"]`` hold the last
observation and info of the ended episodes, with masks ``_final_obs``/``_final_info``) or
``DISABLED`` (reset sub-envs with ``reset(options={"reset_mask": mask})``). Episodes are
truncated after ``max_episode_steps`` steps (the registered 2880 through ``make_vec``);
they never terminate.

``info`` is batched the vector way: every key of the single env's info holds the stacked values
of all sub-envs (leading axis N) with a boolean mask ``_key``; nested dicts (``reward_terms``,
``human_params``) likewise. ``info["sensor"]`` and ``info["truth"]`` are
:class:`~impenv.contracts.RecordBatch` objects: ``info["sensor"][i]`` is sub-env ``i``'s
:class:`~impenv.contracts.SensorBatch` and the stacked arrays (``.position`` (N, n, 2) …,
padded where sub-envs took fewer samples, see ``.count``) serve batched consumers such as
:mod:`impenv.wrappers.batched`.
"""

from impenv.envs.batched_handle.env import BatchedAdmittanceHandleEnv

__all__ = ["BatchedAdmittanceHandleEnv"]
