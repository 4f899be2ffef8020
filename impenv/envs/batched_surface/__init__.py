"""Batched SurfaceForce: N sub-envs stepped together as one ``gymnasium.vector.VectorEnv``.

``gym.make_vec("impenv/SurfaceForce-v0", num_envs=N, vectorization_mode="vector_entry_point",
**kwargs)`` builds :class:`BatchedSurfaceForceEnv`. Sub-env ``i`` reproduces
:class:`~impenv.envs.surface_force.SurfaceForceEnv` with the same arguments bit for bit: same
surface draw, probe physics, ripple, sensors, reward and ``info``.

One module per job:

- :mod:`.env`: the vector env (spaces, reset, step, PD targets, sensors, rewards, info,
  rendering). A sub-env's episode start is the single env's own (one
  :class:`~impenv.envs.surface_force.SurfaceForceEnv` draws it from the sub-env's generator);
  the N actuator ripples and the N sensor filters run as one filter each (``sosfilt`` on
  2N and 4N channels).
- :mod:`.physics`: the N probes' PD control, penalty contact with Coulomb friction and
  pymunk's free-body update in numpy, operation for operation as the single env.
- per-sub-env generators and step noise: :mod:`impenv.envs.batched_handle.randomness`.

Randomness. Sub-env ``i`` owns a generator that draws exactly what the single env's
``np_random`` draws, in the same order (its step noise is drawn a chunk of steps ahead and the
generator rewound at a reset to the draws actually used); ``reset(seed=s)`` seeds sub-env ``i``
with ``s + i`` (as Gymnasium's own vector envs do), a list gives one seed per sub-env.

Autoreset (``metadata["autoreset_mode"]``, Gymnasium 1.x): ``NEXT_STEP`` (default),
``SAME_STEP`` (``info["final_obs"]`` / ``info["final_info"]`` with their masks) or ``DISABLED``
(``reset(options={"reset_mask": mask})``), as :mod:`impenv.envs.batched_handle`. Episodes are
truncated after ``max_episode_steps`` steps (the registered 500 through ``make_vec``); they
never terminate.

``info`` is batched as gymnasium's ``SyncVectorEnv`` batches the single env's infos: every
key holds the stacked values (leading axis N) with a boolean mask ``_key``; ``material`` and
``events`` are object arrays; ``reward_terms`` has its terms only for sub-envs that stepped
(a reset's terms are empty). ``info["sensor"]`` and ``info["truth"]`` are
:class:`~impenv.contracts.RecordBatch` objects of :class:`~impenv.contracts.SensorBatch` and
:class:`~impenv.contracts.ProbeTruth` (``info["sensor"][i]`` is sub-env ``i``'s record; the
stacked arrays are NaN-padded where a sub-env was reset, see ``.count``).
"""

from impenv.envs.batched_surface.env import BatchedSurfaceForceEnv

__all__ = ["BatchedSurfaceForceEnv"]
