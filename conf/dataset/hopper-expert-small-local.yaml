# @package _global_
# hopper-expert (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=hopper level=expert size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for hopper-expert still apply.
defaults:
  - hopper-expert
  - _self_
dataset:
  name: hopper-expert-small-local
  path: ${data_dir}/hopper-expert-small.hdf5
  d4rl_file: null
  sources: null
