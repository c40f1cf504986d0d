# @package _global_
# What every relocate dataset shares (and base/adroit.yaml): evaluated in AdroitHandRelocate-v1,
# D4RL's 200-step limit.
defaults:
  - adroit
  - _self_
dataset:
  env: relocate
  env_id: AdroitHandRelocate-v1
  max_episode_steps: 200
  obs_dim: 39
  action_dim: 30
