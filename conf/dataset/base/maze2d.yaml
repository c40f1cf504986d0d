# @package _global_
# What every maze2d dataset shares (appendix Tables 4-5): data from Minari's D4RL/pointmaze/<level>-v2,
# read from the local Minari folder ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded),
# evaluated in plas/PointMaze_<maze>_D4RL-v3 with D4RL's step limit. D4RL's own HDF5 files are refused
# (hdf5_mismatch). Each D4RL maze2d dataset has 1e6 transitions or more: the paper's CVAE (750, 750).
defaults:
  - d4rl
  - _self_
dataset:
  env: maze2d
  minari_id: D4RL/pointmaze/${dataset.level}-v2   # null = read an HDF5 file (path or d4rl_file)
  hdf5_mismatch: "D4RL's maze2d HDF5 files have 4-d observations (x, y, vx, vy) in D4RL's maze frame and no goal; the eval env gives 8 (gymnasium-robotics' centred frame, with achieved and desired goal): use the Minari dataset (dataset.minari_id)"
  obs_dim: 8                 # flattened: achieved_goal, desired_goal, observation
  action_dim: 2
