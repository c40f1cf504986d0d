# @package _global_
# walker2d-medium made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=medium
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-medium still apply.
defaults:
  - walker2d-medium
  - _self_
dataset:
  name: walker2d-medium-local
  path: ${data_dir}/walker2d-medium.hdf5
  d4rl_file: null
  sources: null
