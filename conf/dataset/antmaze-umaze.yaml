# @package _global_
# D4RL antmaze-umaze-v2 (appendix Tables 4-5): data from Minari's D4RL/antmaze/umaze-v1, read from the local Minari folder
# ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded); evaluated in plas/AntMaze_UMaze_D4RL-v4
# (700 steps, D4RL's limit). D4RL antmaze-umaze-v2 has 1,000,000 transitions: not under 1e6, so the paper's CVAE (750, 750).
# D4RL's own HDF5 files are refused (see hdf5_mismatch).
dataset:
  name: antmaze-umaze
  env_id: plas/AntMaze_UMaze_D4RL-v4
  minari_id: D4RL/antmaze/umaze-v1     # null = read an HDF5 file (dataset.path or d4rl_file) instead
  path: null
  d4rl_file: null
  hdf5_mismatch: "D4RL's antmaze HDF5 files have 29-d observations (qpos with x, y + qvel) and the goal only in infos; the eval env gives 31 (27 without x, y, plus achieved and desired goal): use the Minari dataset (dataset.minari_id)"
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 700
  max_action: 1.0
  obs_dim: 31                # flattened: achieved_goal, desired_goal, observation
  action_dim: 8
  ref_min_score: null        # null = the Minari dataset's metadata, else D4RL's reference returns
  ref_max_score: null
  generate: null
