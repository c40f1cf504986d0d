# @package _global_
# What every kitchen dataset shares (appendix Tables 4-5): data from Minari's D4RL/kitchen/<level>-v2,
# read from the local Minari folder ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded),
# evaluated in the FrankaKitchen-v1 task of the dataset (plas/FrankaKitchen_<tasks>-v1) with D4RL's 280-step
# limit. D4RL's own HDF5 files are refused (hdf5_mismatch).
defaults:
  - d4rl
  - _self_
dataset:
  env: kitchen
  minari_id: D4RL/kitchen/${dataset.level}-v2   # null = read an HDF5 file (path or d4rl_file)
  hdf5_mismatch: "D4RL's kitchen HDF5 files have 60-d observations (joint positions + a 30-d goal); FrankaKitchen-v1 gives joint positions and velocities (59) plus per-task goals: use the Minari dataset (dataset.minari_id)"
  max_episode_steps: 280
  action_dim: 9
