# @package _global_
# D4RL maze2d-large-v1: Minari's D4RL/pointmaze/large-v2 (its family: base/maze2d.yaml).
defaults:
  - base/maze2d
  - _self_
dataset:
  level: large
  env_id: plas/PointMaze_Large_D4RL-v3
  max_episode_steps: 800     # D4RL's limit
