# @package _global_
# walker2d-expert made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=expert
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-expert still apply.
defaults:
  - walker2d-expert
  - _self_
dataset:
  name: walker2d-expert-local
  path: ${data_dir}/walker2d-expert.hdf5
  d4rl_file: null
  sources: null
