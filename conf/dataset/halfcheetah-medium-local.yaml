# @package _global_
# halfcheetah-medium made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=medium
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-medium still apply.
defaults:
  - halfcheetah-medium
  - _self_
dataset:
  name: halfcheetah-medium-local
  path: ${data_dir}/halfcheetah-medium.hdf5
  d4rl_file: null
  sources: null
