# @package _global_
# walker2d-medium-expert made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=medium-expert
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-medium-expert still apply.
defaults:
  - walker2d-medium-expert
  - _self_
dataset:
  name: walker2d-medium-expert-local
  path: ${data_dir}/walker2d-medium-expert.hdf5
  d4rl_file: null
  sources: null
