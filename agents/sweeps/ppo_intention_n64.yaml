# Controlled comparison (issue 11): PPO + HumanIntention on the batched env with 64 sub-envs x 64
# steps (rollout 4,096 steps, minibatch 256, 10 epochs: the same updates per collected step as
# the 16 x 256 setting), x_d band calibration off; otherwise as ppo_intention_calibrate_off.yaml
# (same seeds, same 300k-step budget), to which it is compared.
#   impenv-sweep agents/sweeps/ppo_intention_n64.yaml --max-concurrent 1
name: ppo_intention_n64
env: impenv/AdmittanceHandle-v0
env_kwargs:
  impedance: {human: impedance, preset: low}
seeds: [0, 1]
train:
  algos: [ppo]
  wrappers: [intention]
  wrapper_kwargs: {intention: {calibrate: false}}
  hyperparams:
    ppo: {n_steps: 64, batch_size: 256, n_epochs: 10}
  timesteps: 300000
  n_envs: 64
  vector: batched
  normalize: true
  eval_freq: 100000
  eval_episodes: 1
  checkpoint_freq: 100000
evaluation:
  episodes: 3
  seed: 100000
statistics:
  metrics: [human_effort, deviation]
  reps: 5000
  confidence: 0.95
  seed: 0
