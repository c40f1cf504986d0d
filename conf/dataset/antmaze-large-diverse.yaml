# @package _global_
# D4RL antmaze-large-diverse-v2: Minari's D4RL/antmaze/large-diverse-v1 (its family: base/antmaze.yaml).
defaults:
  - base/antmaze
  - _self_
dataset:
  level: large-diverse
  env_id: plas/AntMaze_Large_D4RL-v4
