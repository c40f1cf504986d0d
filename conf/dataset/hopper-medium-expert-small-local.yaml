# @package _global_
# hopper-medium-expert (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=medium-expert size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-medium-expert still apply.
defaults:
  - hopper-medium-expert
  - _self_
dataset:
  name: hopper-medium-expert-small-local
  path: ${data_dir}/hopper-medium-expert-small.hdf5
  d4rl_file: null
  sources: null
