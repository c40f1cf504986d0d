# @package _global_
# What every hammer dataset shares (and base/adroit.yaml): evaluated in AdroitHandHammer-v1,
# D4RL's 200-step limit.
defaults:
  - adroit
  - _self_
dataset:
  env: hammer
  env_id: AdroitHandHammer-v1
  max_episode_steps: 200
  obs_dim: 46
  action_dim: 26
