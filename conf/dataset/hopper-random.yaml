# @package _global_
# D4RL hopper-random-v2 (its family: base/hopper.yaml; where it is read from: conf/source).
defaults:
  - base/hopper
  - _self_
dataset:
  level: random
  d4rl_file: hopper_random-v2.hdf5
