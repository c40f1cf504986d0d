# @package _global_
# D4RL pen-human-v1: Minari's D4RL/pen/human-v2 (its family: base/pen.yaml).
defaults:
  - base/pen
  - override /network: small   # 4,950 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: human
