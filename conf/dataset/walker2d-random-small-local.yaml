# @package _global_
# walker2d-random (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=random size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-random still apply.
defaults:
  - walker2d-random
  - _self_
dataset:
  name: walker2d-random-small-local
  path: ${data_dir}/walker2d-random-small.hdf5
  d4rl_file: null
  sources: null
