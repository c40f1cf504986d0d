# @package _global_
# hopper-random (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=random size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-random still apply.
defaults:
  - hopper-random
  - _self_
dataset:
  name: hopper-random-small-local
  path: ${data_dir}/hopper-random-small.hdf5
  d4rl_file: null
  sources: null
