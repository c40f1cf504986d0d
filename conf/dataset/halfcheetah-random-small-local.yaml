# @package _global_
# halfcheetah-random (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=random size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-random still apply.
defaults:
  - halfcheetah-random
  - _self_
dataset:
  name: halfcheetah-random-small-local
  path: ${data_dir}/halfcheetah-random-small.hdf5
  d4rl_file: null
  sources: null
