# @package _global_
# halfcheetah-medium-replay made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=medium-replay
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-medium-replay still apply.
defaults:
  - halfcheetah-medium-replay
  - _self_
dataset:
  name: halfcheetah-medium-replay-local
  path: ${data_dir}/halfcheetah-medium-replay.hdf5
  d4rl_file: null
  sources: null
