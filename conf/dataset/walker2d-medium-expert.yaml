# @package _global_
# D4RL walker2d-medium-expert-v2, evaluated in Gymnasium Walker2d-v5.
dataset:
  name: walker2d-medium-expert
  env_id: Walker2d-v5
  path: null                 # null = $D4RL_DATASET_DIR or ~/.d4rl/datasets under d4rl_file
  d4rl_file: walker2d_medium_expert-v2.hdf5
  sources: null              # list of datasets to concatenate instead of one file
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 1000
  max_action: 1.0
  obs_dim: 17
  action_dim: 6
  ref_min_score: null        # null = D4RL's reference returns for dataset.name
  ref_max_score: null
  generate: null
