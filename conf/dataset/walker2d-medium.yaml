# @package _global_
# D4RL walker2d-medium-v2 (its family: base/walker2d.yaml; where it is read from: conf/source).
defaults:
  - base/walker2d
  - _self_
dataset:
  level: medium
  d4rl_file: walker2d_medium-v2.hdf5
