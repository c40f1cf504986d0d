# @package _global_
# D4RL pen-human-v1 (appendix Tables 4-5): data from Minari's D4RL/pen/human-v2, read from the local Minari folder
# ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded); evaluated in AdroitHandPen-v1
# (100 steps, D4RL's limit). D4RL pen-human-v1 has 4,950 transitions: under 1e6, so the small CVAE (appendix A).
# D4RL's own pen-human-v1.hdf5 has this env's observation layout: use it with dataset.path=FILE,
# or dataset.minari_id=null to look for it in D4RL's cache folder.
defaults:
  - override /network: small   # under 1e6 transitions (appendix A)
dataset:
  name: pen-human
  env_id: AdroitHandPen-v1
  minari_id: D4RL/pen/human-v2     # null = read an HDF5 file (dataset.path or d4rl_file) instead
  path: null
  d4rl_file: pen-human-v1.hdf5
  hdf5_mismatch: null
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 100
  max_action: 1.0
  obs_dim: 45
  action_dim: 24
  ref_min_score: null        # null = the Minari dataset's metadata, else D4RL's reference returns
  ref_max_score: null
  generate: null
