# @package _global_
# D4RL antmaze-large-play-v2: Minari's D4RL/antmaze/large-play-v1 (its family: base/antmaze.yaml).
defaults:
  - base/antmaze
  - _self_
dataset:
  level: large-play
  env_id: plas/AntMaze_Large_D4RL-v4
