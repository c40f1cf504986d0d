# @package _global_
# D4RL maze2d-medium-v1 (appendix Tables 4-5): data from Minari's D4RL/pointmaze/medium-v2, read from the local Minari folder
# ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded); evaluated in plas/PointMaze_Medium_D4RL-v3
# (600 steps, D4RL's limit). D4RL maze2d-medium-v1 has 2,000,000 transitions: not under 1e6, so the paper's CVAE (750, 750).
# D4RL's own HDF5 files are refused (see hdf5_mismatch).
dataset:
  name: maze2d-medium
  env_id: plas/PointMaze_Medium_D4RL-v3
  minari_id: D4RL/pointmaze/medium-v2     # null = read an HDF5 file (dataset.path or d4rl_file) instead
  path: null
  d4rl_file: null
  hdf5_mismatch: "D4RL's maze2d HDF5 files have 4-d observations (x, y, vx, vy) in D4RL's maze frame and no goal; the eval env gives 8 (gymnasium-robotics' centred frame, with achieved and desired goal): use the Minari dataset (dataset.minari_id)"
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 600
  max_action: 1.0
  obs_dim: 8                # flattened: achieved_goal, desired_goal, observation
  action_dim: 2
  ref_min_score: null        # null = the Minari dataset's metadata, else D4RL's reference returns
  ref_max_score: null
  generate: null
