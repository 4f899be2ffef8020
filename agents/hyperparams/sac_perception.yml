# rl-zoo3 hyperparameters for impenv, SurfaceForce observed through SurfacePerception
# (mirror of agents.train.DEFAULT_HYPERPARAMS["sac"]
# and the impenv-train defaults; tests/agents/test_rl_zoo.py keeps them equal).
#   python -m agents.zoo train --algo sac --env impenv/SurfaceForce-v0 \
#       --conf-file agents/hyperparams/sac_perception.yml
impenv/SurfaceForce-v0:
  env_wrapper: impenv.wrappers.surface_perception.SurfacePerception
  n_envs: 2
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: true
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_starts: 2000
  train_freq: 4
  gradient_steps: 2
  policy_kwargs: "dict(net_arch=[64, 64])"
