# @package _global_
# hopper-random made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=random
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-random still apply.
defaults:
  - hopper-random
  - _self_
dataset:
  name: hopper-random-local
  path: ${data_dir}/hopper-random.hdf5
  d4rl_file: null
  sources: null
