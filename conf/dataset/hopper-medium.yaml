# @package _global_
# D4RL hopper-medium-v2 (its family: base/hopper.yaml; where it is read from: conf/source).
defaults:
  - base/hopper
  - _self_
dataset:
  level: medium
  d4rl_file: hopper_medium-v2.hdf5
