# @package _global_
# D4RL walker2d-random-v2 (its family: base/walker2d.yaml; where it is read from: conf/source).
defaults:
  - base/walker2d
  - _self_
dataset:
  level: random
  d4rl_file: walker2d_random-v2.hdf5
