# @package _global_
# D4RL antmaze-medium-diverse-v2: Minari's D4RL/antmaze/medium-diverse-v1 (its family: base/antmaze.yaml).
defaults:
  - base/antmaze
  - _self_
dataset:
  level: medium-diverse
  env_id: plas/AntMaze_Medium_D4RL-v4
