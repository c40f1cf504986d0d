# @package _global_
# What every pen dataset shares (and base/adroit.yaml): evaluated in AdroitHandPen-v1,
# D4RL's 100-step limit.
defaults:
  - adroit
  - _self_
dataset:
  env: pen
  env_id: AdroitHandPen-v1
  max_episode_steps: 100
  obs_dim: 45
  action_dim: 24
