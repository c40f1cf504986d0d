# @package _global_
# What every walker2d dataset shares: D4RL's walker2d-*-v2 data (or plas-collect's copies: conf/source),
# evaluated in Gymnasium Walker2d-v5 (the observation and action sizes of D4RL's v2 env), D4RL's 1000-step
# limit.
defaults:
  - d4rl
  - _self_
dataset:
  env: walker2d
  env_id: Walker2d-v5
  max_episode_steps: 1000
  obs_dim: 17
  action_dim: 6
