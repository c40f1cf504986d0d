# @package _global_
# hopper-medium-replay made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=medium-replay
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-medium-replay still apply.
defaults:
  - hopper-medium-replay
  - _self_
dataset:
  name: hopper-medium-replay-local
  path: ${data_dir}/hopper-medium-replay.hdf5
  d4rl_file: null
  sources: null
