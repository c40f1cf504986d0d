# @package _global_
# halfcheetah-medium (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=medium size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-medium still apply.
defaults:
  - halfcheetah-medium
  - _self_
dataset:
  name: halfcheetah-medium-small-local
  path: ${data_dir}/halfcheetah-medium-small.hdf5
  d4rl_file: null
  sources: null
