# @package _global_
# D4RL hammer-human-v1: Minari's D4RL/hammer/human-v2 (its family: base/hammer.yaml).
defaults:
  - base/hammer
  - override /network: small   # 11,310 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: human
