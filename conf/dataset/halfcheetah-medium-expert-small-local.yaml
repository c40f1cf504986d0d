# @package _global_
# halfcheetah-medium-expert (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=medium-expert size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-medium-expert still apply.
defaults:
  - halfcheetah-medium-expert
  - _self_
dataset:
  name: halfcheetah-medium-expert-small-local
  path: ${data_dir}/halfcheetah-medium-expert-small.hdf5
  d4rl_file: null
  sources: null
