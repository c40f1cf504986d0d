# @package _global_
# walker2d-random made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=random
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-random still apply.
defaults:
  - walker2d-random
  - _self_
dataset:
  name: walker2d-random-local
  path: ${data_dir}/walker2d-random.hdf5
  d4rl_file: null
  sources: null
