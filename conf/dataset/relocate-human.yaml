# @package _global_
# D4RL relocate-human-v1 (appendix Tables 4-5): data from Minari's D4RL/relocate/human-v2, read from the local Minari folder
# ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded); evaluated in AdroitHandRelocate-v1
# (200 steps, D4RL's limit). D4RL relocate-human-v1 has 9,942 transitions: under 1e6, so the small CVAE (appendix A).
# D4RL's own relocate-human-v1.hdf5 has this env's observation layout: use it with dataset.path=FILE,
# or dataset.minari_id=null to look for it in D4RL's cache folder.
defaults:
  - override /network: small   # under 1e6 transitions (appendix A)
dataset:
  name: relocate-human
  env_id: AdroitHandRelocate-v1
  minari_id: D4RL/relocate/human-v2     # null = read an HDF5 file (dataset.path or d4rl_file) instead
  path: null
  d4rl_file: relocate-human-v1.hdf5
  hdf5_mismatch: null
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 200
  max_action: 1.0
  obs_dim: 39
  action_dim: 30
  ref_min_score: null        # null = the Minari dataset's metadata, else D4RL's reference returns
  ref_max_score: null
  generate: null
