# @package _global_
# D4RL kitchen-complete-v0: Minari's D4RL/kitchen/complete-v2 (its family: base/kitchen.yaml).
defaults:
  - base/kitchen
  - override /network: small   # 3,680 transitions: under 1e6 (appendix A)
  - _self_
dataset:
  level: complete
  env_id: plas/FrankaKitchen_MicrowaveKettleLightSlider-v1
  obs_dim: 81                # flattened: achieved_goal, desired_goal, observation
