# @package _global_
# D4RL door-human-v1: Minari's D4RL/door/human-v2 (its family: base/door.yaml).
defaults:
  - base/door
  - override /network: small   # 6,729 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: human
