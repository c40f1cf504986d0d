# @package _global_
# D4RL door-cloned-v1: Minari's D4RL/door/cloned-v2 (its family: base/door.yaml).
# 1,000,000 transitions: not under 1e6, so the paper's CVAE (750, 750).
defaults:
  - base/door
  - _self_
dataset:
  level: cloned
