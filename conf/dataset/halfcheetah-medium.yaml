# @package _global_
# D4RL halfcheetah-medium-v2 (its family: base/halfcheetah.yaml; where it is read from: conf/source).
defaults:
  - base/halfcheetah
  - _self_
dataset:
  level: medium
  d4rl_file: halfcheetah_medium-v2.hdf5
