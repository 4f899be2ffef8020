# rl-zoo3 hyperparameters for impenv, AdmittanceHandle observed through HumanIntention
# (mirror of agents.train.DEFAULT_HYPERPARAMS["ppo"]
# and the impenv-train defaults; tests/agents/test_rl_zoo.py keeps them equal).
#   python -m agents.zoo train --algo ppo --env impenv/AdmittanceHandle-v0 \
#       --conf-file agents/hyperparams/ppo_intention.yml
impenv/AdmittanceHandle-v0:
  env_wrapper: impenv.wrappers.human_intention.HumanIntention
  n_envs: 2
  n_timesteps: !!float 1e5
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
