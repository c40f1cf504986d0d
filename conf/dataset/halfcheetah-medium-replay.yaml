# @package _global_
# D4RL halfcheetah-medium-replay-v2 (its family: base/halfcheetah.yaml; where it is read from: conf/source).
defaults:
  - base/halfcheetah
  - override /network: small   # under 1e6 transitions (appendix A)
  - _self_
dataset:
  level: medium-replay
  d4rl_file: halfcheetah_medium_replay-v2.hdf5
