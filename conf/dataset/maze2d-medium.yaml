# @package _global_
# D4RL maze2d-medium-v1: Minari's D4RL/pointmaze/medium-v2 (its family: base/maze2d.yaml).
defaults:
  - base/maze2d
  - _self_
dataset:
  level: medium
  env_id: plas/PointMaze_Medium_D4RL-v3
  max_episode_steps: 600     # D4RL's limit
