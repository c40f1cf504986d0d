# @package _global_
# D4RL pen-expert-v1: Minari's D4RL/pen/expert-v2 (its family: base/pen.yaml).
defaults:
  - base/pen
  - override /network: small   # 499,206 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: expert
