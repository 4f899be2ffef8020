# Controlled comparison (issue 11): PPO + HumanIntention on the batched env, impedance human,
# with the intention estimator's x_d band calibration off (calibrate: false); everything else as
# baselines_batched.yaml. Paired with ppo_intention_calibrate_on.yaml (same seeds, same budget).
#   impenv-sweep agents/sweeps/ppo_intention_calibrate_off.yaml --max-concurrent 1
name: ppo_intention_calibrate_off
env: impenv/AdmittanceHandle-v0
env_kwargs:
  impedance: {human: impedance, preset: low}
seeds: [0, 1]
train:
  algos: [ppo]
  wrappers: [intention]
  wrapper_kwargs: {intention: {calibrate: false}}
  hyperparams:
    ppo: {n_steps: 256, batch_size: 256, n_epochs: 10}
  timesteps: 300000
  n_envs: 16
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
