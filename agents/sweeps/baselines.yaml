# Baselines of impenv/AdmittanceHandle-v0 (issue 11): scripted controllers and PPO/SAC with and
# without the HumanIntention observation wrapper, on both simulated humans, 3 seeds each; human
# effort and deviation from x_d as IQM and mean over seeds with 95 % stratified bootstrap CIs.
#   impenv-sweep agents/sweeps/baselines.yaml --out runs/sweep/baselines [--address ADDR]
# 12 scripted trials (seconds each) and 24 training trials of 300k steps (one CPU each): a job
# for a cluster or a free multi-core machine. docs/baselines.md has the results, how they were
# produced and what was reduced.
name: baselines
env: impenv/AdmittanceHandle-v0
env_kwargs:
  impedance: {human: impedance, preset: low}
  two_link: {human: two_link, preset: low}
seeds: 3
scripted: [passive, intention]
train:
  algos: [ppo, sac]
  wrappers: [none, intention]
  timesteps: 300000
  n_envs: 1
  normalize: true
  eval_freq: 20000
  eval_episodes: 2
  checkpoint_freq: 100000
evaluation:
  episodes: 3        # full episodes (2,880 steps, 28.8 s); seeds 100000 + 3 s + i
  seed: 100000
statistics:
  metrics: [human_effort, deviation]
  reps: 5000
  confidence: 0.95
  seed: 0
