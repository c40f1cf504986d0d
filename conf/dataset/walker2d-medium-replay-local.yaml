# @package _global_
# walker2d-medium-replay made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=medium-replay
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-medium-replay still apply.
defaults:
  - walker2d-medium-replay
  - _self_
dataset:
  name: walker2d-medium-replay-local
  path: ${data_dir}/walker2d-medium-replay.hdf5
  d4rl_file: null
  sources: null
