# rl-zoo3 hyperparameters for impenv (mirror of agents.train.DEFAULT_HYPERPARAMS["ppo"]).
#   python -m rl_zoo3.train --algo ppo --env impenv/AdmittanceHandle-v0 --gym-packages impenv \
#       --conf-file agents/hyperparams/ppo.yml
# The HumanIntention-wrapped variant uses the same entry with
#   env_wrapper: impenv.wrappers.human_intention.HumanIntention
impenv/AdmittanceHandle-v0:
  n_envs: 2
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"

impenv/SurfaceForce-v0:
  n_envs: 2
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
