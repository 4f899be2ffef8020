# Smoke sweep: every code path of impenv-sweep in a few minutes on 2 cores.
#   impenv-sweep agents/sweeps/smoke.yaml --out runs/sweep/smoke
# 2 scripted policies + PPO with and without the HumanIntention wrapper, 2 seeds, both humans,
# one short evaluation episode; the PPO budget is far too small to learn anything.
name: smoke
env: impenv/AdmittanceHandle-v0
env_kwargs:
  impedance: {human: impedance}
  two_link: {human: two_link}
seeds: 2
scripted: [passive, intention]
train:
  algos: [ppo]
  wrappers: [none, intention]
  timesteps: 512
  hyperparams:
    ppo: {n_steps: 256, batch_size: 64}
  eval_freq: 512
  eval_episodes: 1
  checkpoint_freq: 512
  max_episode_steps: 200
evaluation:
  episodes: 1
  max_steps: 300
statistics:
  metrics: [human_effort, deviation]
  reps: 2000
