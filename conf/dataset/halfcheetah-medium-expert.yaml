# @package _global_
# D4RL halfcheetah-medium-expert-v2 (its family: base/halfcheetah.yaml; where it is read from: conf/source).
defaults:
  - base/halfcheetah
  - override /max_latent_action: mla0.5   # best in Figure 6 (appendix C)
  - _self_
dataset:
  level: medium-expert
  d4rl_file: halfcheetah_medium_expert-v2.hdf5
