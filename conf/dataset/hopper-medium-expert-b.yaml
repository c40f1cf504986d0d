# @package _global_
# The paper's hopper-medium-expert(b): hopper-medium-v2 and hopper-expert-v2 concatenated by the loader
# (D4RL's own hopper-medium-expert was medium-replay + expert when the paper was written: the "(a)").
dataset:
  name: hopper-medium-expert-b
  env_id: Hopper-v5
  path: null
  d4rl_file: null
  sources:
    - {name: hopper-medium, d4rl_file: hopper_medium-v2.hdf5, path: null}
    - {name: hopper-expert, d4rl_file: hopper_expert-v2.hdf5, path: null}
  transitions: qlearning
  max_episode_steps: 1000
  max_action: 1.0
  obs_dim: 11
  action_dim: 3
  ref_min_score: null
  ref_max_score: null
  generate: null
