# @package _global_
# D4RL antmaze-medium-play-v2: Minari's D4RL/antmaze/medium-play-v1 (its family: base/antmaze.yaml).
defaults:
  - base/antmaze
  - _self_
dataset:
  level: medium-play
  env_id: plas/AntMaze_Medium_D4RL-v4
