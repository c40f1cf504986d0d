# @package _global_
# D4RL halfcheetah-random-v2 (its family: base/halfcheetah.yaml; where it is read from: conf/source).
defaults:
  - base/halfcheetah
  - _self_
dataset:
  level: random
  d4rl_file: halfcheetah_random-v2.hdf5
