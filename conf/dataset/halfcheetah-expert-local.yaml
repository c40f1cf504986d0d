# @package _global_
# halfcheetah-expert made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=expert
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-expert still apply.
defaults:
  - halfcheetah-expert
  - _self_
dataset:
  name: halfcheetah-expert-local
  path: ${data_dir}/halfcheetah-expert.hdf5
  d4rl_file: null
  sources: null
