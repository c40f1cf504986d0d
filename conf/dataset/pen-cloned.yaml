# @package _global_
# D4RL pen-cloned-v1: Minari's D4RL/pen/cloned-v2 (its family: base/pen.yaml).
defaults:
  - base/pen
  - override /network: small   # 500,000 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: cloned
