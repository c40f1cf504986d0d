# @package _global_
# A small medium-replay-style Hopper dataset that plas makes itself on first use (nothing to download), with
# D4RL's recipe: the whole replay buffer of a brief (20,000-step) SB3 SAC run (plas-collect's settings,
# docs/DATASETS.md), in D4RL's layout. Later runs reuse the file; delete it to collect again. (The 8,000-step
# buffer used before had too little coverage for PLAS to improve on its decoder: it ended level with it.)
defaults:
  - /source: d4rl            # the file named here (it is made here, not by plas-collect)
  - _self_
dataset:
  name: hopper-quickstart-replay-20k
  env_id: Hopper-v5
  path: ${data_dir}/hopper-quickstart-replay-20k.hdf5
  max_episode_steps: 1000
  obs_dim: 11
  action_dim: 3
  ref_min_score: -20.272305  # D4RL's hopper reference returns
  ref_max_score: 3234.3
  generate:                  # made when dataset.path is missing
    level: medium-replay     # the SAC run's replay data up to its "medium" point
    seed: 0
    collect:                 # plas-collect settings (conf/collect.yaml) for this file
      env: hopper
      agent: {net_arch: [64, 64], learning_starts: 1000}
      eval: {every: 2000, episodes: 3}
      checkpoint: {every: 2000}
      medium:
        max_steps: 20000     # a brief run: it stops here, well short of D4RL's medium return
        at_budget: use       # the policy and the replay data at 20,000 steps are the "medium point"
      progress: true
