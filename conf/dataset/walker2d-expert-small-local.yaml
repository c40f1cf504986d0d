# @package _global_
# walker2d-expert (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=walker2d level=expert size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for walker2d-expert still apply.
defaults:
  - walker2d-expert
  - _self_
dataset:
  name: walker2d-expert-small-local
  path: ${data_dir}/walker2d-expert-small.hdf5
  d4rl_file: null
  sources: null
