# @package _global_
# What every door dataset shares (and base/adroit.yaml): evaluated in AdroitHandDoor-v1,
# D4RL's 200-step limit.
defaults:
  - adroit
  - _self_
dataset:
  env: door
  env_id: AdroitHandDoor-v1
  max_episode_steps: 200
  obs_dim: 39
  action_dim: 28
