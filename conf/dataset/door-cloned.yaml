# @package _global_
# D4RL door-cloned-v1 (appendix Tables 4-5): data from Minari's D4RL/door/cloned-v2, read from the local Minari folder
# ($MINARI_DATASETS_PATH or ~/.minari/datasets; never downloaded); evaluated in AdroitHandDoor-v1
# (200 steps, D4RL's limit). D4RL door-cloned-v1 has 1,000,000 transitions: not under 1e6, so the paper's CVAE (750, 750).
# D4RL's own door-cloned-v1.hdf5 has this env's observation layout: use it with dataset.path=FILE,
# or dataset.minari_id=null to look for it in D4RL's cache folder.
dataset:
  name: door-cloned
  env_id: AdroitHandDoor-v1
  minari_id: D4RL/door/cloned-v2     # null = read an HDF5 file (dataset.path or d4rl_file) instead
  path: null
  d4rl_file: door-cloned-v1.hdf5
  hdf5_mismatch: null
  sources: null
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 200
  max_action: 1.0
  obs_dim: 39
  action_dim: 28
  ref_min_score: null        # null = the Minari dataset's metadata, else D4RL's reference returns
  ref_max_score: null
  generate: null
