# @package _global_
# D4RL maze2d-umaze-v1: Minari's D4RL/pointmaze/umaze-v2 (its family: base/maze2d.yaml).
defaults:
  - base/maze2d
  - _self_
dataset:
  level: umaze
  env_id: plas/PointMaze_UMaze_D4RL-v3
  max_episode_steps: 300     # D4RL's limit
