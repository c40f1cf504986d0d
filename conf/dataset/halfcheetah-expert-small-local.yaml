# @package _global_
# halfcheetah-expert (small) made on this machine with D4RL's recipe: first run
#   plas-collect env=halfcheetah level=expert size=small
# which writes the file below (docs/DATASETS.md). The paper's settings for halfcheetah-expert still apply.
defaults:
  - halfcheetah-expert
  - _self_
dataset:
  name: halfcheetah-expert-small-local
  path: ${data_dir}/halfcheetah-expert-small.hdf5
  d4rl_file: null
  sources: null
