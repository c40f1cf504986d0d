# @package _global_
# D4RL hopper-expert-v2 (its family: base/hopper.yaml; where it is read from: conf/source).
defaults:
  - base/hopper
  - _self_
dataset:
  level: expert
  d4rl_file: hopper_expert-v2.hdf5
