# @package _global_
# D4RL antmaze-umaze-diverse-v2: Minari's D4RL/antmaze/umaze-diverse-v1 (its family: base/antmaze.yaml).
defaults:
  - base/antmaze
  - _self_
dataset:
  level: umaze-diverse
  env_id: plas/AntMaze_UMaze_D4RL-v4
  max_episode_steps: 700        # D4RL's limit in the U-maze
