# @package _global_
# What every hopper dataset shares: D4RL's hopper-*-v2 data (or plas-collect's copies: conf/source),
# evaluated in Gymnasium Hopper-v5 (the observation and action sizes of D4RL's v2 env), D4RL's 1000-step
# limit.
defaults:
  - d4rl
  - _self_
dataset:
  env: hopper
  env_id: Hopper-v5
  max_episode_steps: 1000
  obs_dim: 11
  action_dim: 3
