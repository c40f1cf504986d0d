# @package _global_
# What every antmaze dataset shares (appendix Tables 4-5): data from Minari's D4RL/antmaze/<level>-v1,
# read from the local Minari folder ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded),
# evaluated in plas/AntMaze_<maze>_D4RL-v4 with D4RL's step limit. D4RL's own HDF5 files are refused
# (hdf5_mismatch). Each D4RL antmaze dataset has 1,000,000 transitions: not under 1e6, so the paper's CVAE.
defaults:
  - d4rl
  - _self_
dataset:
  env: antmaze
  minari_id: D4RL/antmaze/${dataset.level}-v1   # null = read an HDF5 file (path or d4rl_file)
  hdf5_mismatch: "D4RL's antmaze HDF5 files have 29-d observations (qpos with x, y + qvel) and the goal only in infos; the eval env gives 31 (27 without x, y, plus achieved and desired goal): use the Minari dataset (dataset.minari_id)"
  max_episode_steps: 1000
  obs_dim: 31                # flattened: achieved_goal, desired_goal, observation
  action_dim: 8
