# @package _global_
# D4RL kitchen-partial-v0: Minari's D4RL/kitchen/partial-v2 (its family: base/kitchen.yaml).
defaults:
  - base/kitchen
  - override /network: small   # 136,950 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: partial
  env_id: plas/FrankaKitchen_MicrowaveKettleLightSlider-v1
  obs_dim: 81                # flattened: achieved_goal, desired_goal, observation
