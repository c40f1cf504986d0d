# @package _global_
# A small Hopper dataset that plas makes itself on first use (nothing to download), in D4RL's layout.
dataset:
  name: hopper-random-small
  env_id: Hopper-v5
  path: ${data_dir}/hopper-random-small.hdf5
  d4rl_file: null
  sources: null
  transitions: qlearning
  max_episode_steps: 1000
  max_action: 1.0
  obs_dim: 11
  action_dim: 3
  ref_min_score: null        # D4RL's hopper reference returns
  ref_max_score: null
  generate:                  # made when dataset.path is missing
    level: random            # uniform random actions
    transitions: 20000
    seed: 0
