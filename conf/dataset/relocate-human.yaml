# @package _global_
# D4RL relocate-human-v1: Minari's D4RL/relocate/human-v2 (its family: base/relocate.yaml).
defaults:
  - base/relocate
  - override /network: small   # 9,942 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: human
