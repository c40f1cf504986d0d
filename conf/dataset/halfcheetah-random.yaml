# @package _global_
# D4RL halfcheetah-random-v2, evaluated in Gymnasium HalfCheetah-v5.
dataset:
  name: halfcheetah-random
  env_id: HalfCheetah-v5
  path: null                 # null = $D4RL_DATASET_DIR or ~/.d4rl/datasets under d4rl_file
  d4rl_file: halfcheetah_random-v2.hdf5
  sources: null              # list of datasets to concatenate instead of one file
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 1000
  max_action: 1.0
  obs_dim: 17
  action_dim: 6
  ref_min_score: null        # null = D4RL's reference returns for dataset.name
  ref_max_score: null
  generate: null
