# @package _global_
# D4RL walker2d-medium-expert-v2 (its family: base/walker2d.yaml; where it is read from: conf/source).
defaults:
  - base/walker2d
  - _self_
dataset:
  level: medium-expert
  d4rl_file: walker2d_medium_expert-v2.hdf5
