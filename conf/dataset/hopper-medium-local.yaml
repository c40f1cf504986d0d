# @package _global_
# hopper-medium made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=medium
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-medium still apply.
defaults:
  - hopper-medium
  - _self_
dataset:
  name: hopper-medium-local
  path: ${data_dir}/hopper-medium.hdf5
  d4rl_file: null
  sources: null
