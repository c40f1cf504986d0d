# @package _global_
# What every halfcheetah dataset shares: D4RL's halfcheetah-*-v2 data (or plas-collect's copies: conf/source),
# evaluated in Gymnasium HalfCheetah-v5 (the observation and action sizes of D4RL's v2 env), D4RL's 1000-step
# limit.
defaults:
  - d4rl
  - _self_
dataset:
  env: halfcheetah
  env_id: HalfCheetah-v5
  max_episode_steps: 1000
  obs_dim: 17
  action_dim: 6
