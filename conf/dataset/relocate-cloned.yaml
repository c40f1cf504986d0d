# @package _global_
# D4RL relocate-cloned-v1: Minari's D4RL/relocate/cloned-v2 (its family: base/relocate.yaml).
# 1,000,000 transitions: not under 1e6, so the paper's CVAE (750, 750).
defaults:
  - base/relocate
  - _self_
dataset:
  level: cloned
