# @package _global_
# D4RL hammer-cloned-v1: Minari's D4RL/hammer/cloned-v2 (its family: base/hammer.yaml).
# 1,000,000 transitions: not under 1e6, so the paper's CVAE (750, 750).
defaults:
  - base/hammer
  - _self_
dataset:
  level: cloned
