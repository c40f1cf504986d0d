# @package _global_
# D4RL antmaze-umaze-v2: Minari's D4RL/antmaze/umaze-v1 (its family: base/antmaze.yaml).
defaults:
  - base/antmaze
  - _self_
dataset:
  level: umaze
  env_id: plas/AntMaze_UMaze_D4RL-v4
  max_episode_steps: 700        # D4RL's limit in the U-maze
