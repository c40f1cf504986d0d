# @package _global_
# D4RL kitchen-mixed-v0: Minari's D4RL/kitchen/mixed-v2 (its family: base/kitchen.yaml).
defaults:
  - base/kitchen
  - override /network: small   # 136,950 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: mixed
  env_id: plas/FrankaKitchen_MicrowaveKettleBottomBurnerLight-v1
  obs_dim: 83                # flattened: achieved_goal, desired_goal, observation
