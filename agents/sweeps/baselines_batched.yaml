# Baselines of impenv/AdmittanceHandle-v0 (issue 11) with PPO trained on the batched vector env
# (agents.vector: one process, 16 sub-envs stepped together, batched HumanIntention): passive,
# scripted intention, and PPO with and without the HumanIntention wrapper, both humans (preset
# low), 3 seeds each; human effort and deviation from x_d as IQM and mean over seeds with 95 %
# stratified bootstrap CIs and t intervals.
#   impenv-sweep agents/sweeps/baselines_batched.yaml --max-concurrent 2 --out runs/sweep/baselines_batched
# 12 scripted trials (seconds each) and 12 PPO trials of 300k steps, one CPU each (a batched
# trial is one process). docs/baselines.md has the results, the wall times and the machine load.
# Differs from baselines.yaml in: batched training (16 sub-envs, n_steps 256, so a rollout is
# 4,096 steps as 4 x 1,024 and the minibatch updates per sample stay those of the defaults), and
# no SAC (SAC gains nothing from 16 sub-envs stepped together; the batched path is for PPO).
name: baselines_batched
env: impenv/AdmittanceHandle-v0
env_kwargs:
  impedance: {human: impedance, preset: low}
  two_link: {human: two_link, preset: low}
seeds: 3
scripted: [passive, intention]
train:
  algos: [ppo]
  wrappers: [none, intention]
  hyperparams:
    ppo: {n_steps: 256, batch_size: 256, n_epochs: 10}   # others: agents.train defaults
  timesteps: 300000
  n_envs: 16
  vector: batched
  normalize: true
  eval_freq: 100000
  eval_episodes: 1
  checkpoint_freq: 100000
evaluation:
  episodes: 3        # full episodes (2,880 steps, 28.8 s); seeds 100000 + 3 s + i
  seed: 100000
statistics:
  metrics: [human_effort, deviation]
  reps: 5000
  confidence: 0.95
  seed: 0
