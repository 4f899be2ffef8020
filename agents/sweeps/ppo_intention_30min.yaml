# Issue 11 acceptance: does PPO + HumanIntention on the batched env reach the scripted intention
# controller's human effort within 30 min of wall time per trial (training + evaluation) on this
# machine? Impedance human (preset low), 3 seeds, the scripted intention controller scored on
# the same evaluation episodes (seed s: episodes 100000 + 3 s + i).
#   impenv-sweep agents/sweeps/ppo_intention_30min.yaml --max-concurrent 2
# Training stops at train.time_budget seconds of wall time (timesteps is only a cap); each
# trial's results.csv row records the steps reached (trained_timesteps) and train/eval times.
# The wrapper's x_d band calibration is off (calibrate: false): on two paired seeds at 300k steps
# it cost 0.05 N of effort (ppo_intention_calibrate_on/off.yaml, docs/baselines.md).
# PPO settings as baselines_batched.yaml (16 sub-envs x 256 steps, minibatch 256, 10 epochs,
# agents.train defaults otherwise); in-training evaluation and checkpoints every 500k steps (the
# table scores the final model; fewer evaluations leave more of the budget to training).
# docs/baselines.md has the results, the steps reached, the wall times and the machine load.
name: ppo_intention_30min
env: impenv/AdmittanceHandle-v0
env_kwargs:
  impedance: {human: impedance, preset: low}
seeds: 3
scripted: [intention]
train:
  algos: [ppo]
  wrappers: [intention]
  wrapper_kwargs: {intention: {calibrate: false}}
  hyperparams:
    ppo: {n_steps: 256, batch_size: 256, n_epochs: 10}
  timesteps: 20000000
  time_budget: 1650
  n_envs: 16
  vector: batched
  normalize: true
  eval_freq: 500000
  eval_episodes: 1
  checkpoint_freq: 500000
evaluation:
  episodes: 3
  seed: 100000
statistics:
  metrics: [human_effort, deviation]
  reps: 5000
  confidence: 0.95
  seed: 0
