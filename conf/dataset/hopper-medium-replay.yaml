# @package _global_
# D4RL hopper-medium-replay-v2 (its family: base/hopper.yaml; where it is read from: conf/source).
defaults:
  - base/hopper
  - override /network: small             # under 1e6 transitions (appendix A)
  - override /max_latent_action: mla0.5  # best in Figure 6 (appendix C)
  - _self_
dataset:
  level: medium-replay
  d4rl_file: hopper_medium_replay-v2.hdf5
