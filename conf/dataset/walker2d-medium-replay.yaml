# @package _global_
# D4RL walker2d-medium-replay-v2 (its family: base/walker2d.yaml; where it is read from: conf/source).
defaults:
  - base/walker2d
  - override /network: small   # under 1e6 transitions (appendix A)
  - _self_
dataset:
  level: medium-replay
  d4rl_file: walker2d_medium_replay-v2.hdf5
