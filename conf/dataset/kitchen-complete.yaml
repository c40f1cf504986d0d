# @package _global_
# D4RL kitchen-complete-v0 (appendix Tables 4-5): data from Minari's D4RL/kitchen/complete-v2, read from the local Minari folder
# ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded); evaluated in plas/FrankaKitchen_MicrowaveKettleLightSlider-v1
# (280 steps, D4RL's limit). D4RL kitchen-complete-v0 has 3,680 transitions: under 1e6, so the small CVAE (appendix A).
# D4RL's own HDF5 files are refused (see hdf5_mismatch).
defaults:
  - override /network: small   # under 1e6 transitions (appendix A)
dataset:
  name: kitchen-complete
  env_id: plas/FrankaKitchen_MicrowaveKettleLightSlider-v1
  minari_id: D4RL/kitchen/complete-v2     # null = read an HDF5 file (dataset.path or d4rl_file) instead
  path: null
  d4rl_file: null
  hdf5_mismatch: "D4RL's kitchen HDF5 files have 60-d observations (joint positions + a 30-d goal); FrankaKitchen-v1 gives joint positions and velocities (59) plus per-task goals: use the Minari dataset (dataset.minari_id)"
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 280
  max_action: 1.0
  obs_dim: 81                # flattened: achieved_goal, desired_goal, observation
  action_dim: 9
  ref_min_score: null        # null = the Minari dataset's metadata, else D4RL's reference returns
  ref_max_score: null
  generate: null
