# @package _global_
# halfcheetah-medium-expert made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=medium-expert
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-medium-expert still apply.
defaults:
  - halfcheetah-medium-expert
  - _self_
dataset:
  name: halfcheetah-medium-expert-local
  path: ${data_dir}/halfcheetah-medium-expert.hdf5
  d4rl_file: null
  sources: null
