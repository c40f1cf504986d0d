# @package _global_
# hopper-medium (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=medium size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-medium still apply.
defaults:
  - hopper-medium
  - _self_
dataset:
  name: hopper-medium-small-local
  path: ${data_dir}/hopper-medium-small.hdf5
  d4rl_file: null
  sources: null
