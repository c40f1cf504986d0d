# @package _global_
# The paper's "(b)" for walker2d: D4RL's walker2d-medium-v2 and walker2d-expert-v2 concatenated
# by the loader, episode boundaries kept, with walker2d-medium-expert's settings (D4RL v2's
# walker2d-medium-expert is the same two datasets in one file).
# source=local / local-small: plas-collect's medium and expert files, concatenated the same way.
defaults:
  - base/walker2d
  - _self_
dataset:
  level: medium-expert-b
  sources:                   # read and concatenated in this order
    - {name: walker2d-medium, d4rl_file: walker2d_medium-v2.hdf5}
    - {name: walker2d-expert, d4rl_file: walker2d_expert-v2.hdf5}
