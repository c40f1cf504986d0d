# @package _global_
# The paper's "(b)" for halfcheetah: D4RL's halfcheetah-medium-v2 and halfcheetah-expert-v2 concatenated
# by the loader, episode boundaries kept, with halfcheetah-medium-expert's settings (D4RL v2's
# halfcheetah-medium-expert is the same two datasets in one file).
# source=local / local-small: plas-collect's medium and expert files, concatenated the same way.
defaults:
  - base/halfcheetah
  - override /max_latent_action: mla0.5   # halfcheetah-medium-expert's (appendix C)
  - _self_
dataset:
  level: medium-expert-b
  sources:                   # read and concatenated in this order
    - {name: halfcheetah-medium, d4rl_file: halfcheetah_medium-v2.hdf5}
    - {name: halfcheetah-expert, d4rl_file: halfcheetah_expert-v2.hdf5}
