# @package _global_
# Any local Minari dataset (read from $MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded):
#   plas dataset=minari dataset.minari_id=mujoco/hopper/medium-v0
# evaluated in the env the dataset records for evaluation (its eval_env_spec, else the env that collected it).
# Reference returns: the dataset's metadata, else D4RL's for the D4RL dataset the id re-creates
# (mujoco/hopper/medium-v0 -> hopper-medium), else none (raw returns only).
dataset:
  name: minari
  env_id: minari:${dataset.minari_id}   # or a Gymnasium id; null = training only
  minari_id: ???             # required: dataset.minari_id=NAMESPACE/NAME-vN
  path: null
  d4rl_file: null
  hdf5_mismatch: null
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: null    # null = the limit in the dataset's env spec
  max_action: 1.0
  obs_dim: null              # null = taken from the data
  action_dim: null
  ref_min_score: null
  ref_max_score: null
  generate: null
