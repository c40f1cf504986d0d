# @package _global_
# Any local Minari dataset (read from $MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded):
#   plas dataset=minari dataset.minari_id=mujoco/hopper/medium-v0
# evaluated in the env the dataset records for evaluation (its eval_env_spec, else the env that collected it).
# Reference returns: the dataset's metadata, else D4RL's for the D4RL dataset the id re-creates
# (mujoco/hopper/medium-v0 -> hopper-medium), else none (raw returns only).
defaults:
  - /source: d4rl            # the data named here (source=local is for plas-collect's datasets only)
  - _self_
dataset:
  name: minari
  env_id: minari:${dataset.minari_id}   # or a Gymnasium id; null = training only
  minari_id: ???             # required: dataset.minari_id=NAMESPACE/NAME-vN
  max_episode_steps: null    # null = the limit in the dataset's env spec
  obs_dim: null              # null = taken from the data
  action_dim: null
