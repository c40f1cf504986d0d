# @package _global_
# What every Adroit dataset shares (appendix Tables 4-5; per env: base/pen.yaml, hammer, door, relocate):
# data from Minari's D4RL/<env>/<level>-v2, read from the local Minari folder ($MINARI_DATASETS_PATH or
# ~/.minari/datasets; never downloaded), evaluated in AdroitHand<Env>-v1 with D4RL's step limit. D4RL's own
# <env>-<level>-v1.hdf5 has the env's observation layout: use it with dataset.path=FILE, or
# dataset.minari_id=null to look for it in D4RL's cache folder.
defaults:
  - d4rl
  - _self_
dataset:
  minari_id: D4RL/${dataset.env}/${dataset.level}-v2   # null = read the HDF5 file (path or d4rl_file)
  d4rl_file: ${dataset.env}-${dataset.level}-v1.hdf5
