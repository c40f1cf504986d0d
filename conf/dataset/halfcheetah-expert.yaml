# @package _global_
# D4RL halfcheetah-expert-v2 (its family: base/halfcheetah.yaml; where it is read from: conf/source).
defaults:
  - base/halfcheetah
  - _self_
dataset:
  level: expert
  d4rl_file: halfcheetah_expert-v2.hdf5
