# @package _global_
# The paper's hopper-medium-expert(b): D4RL's hopper-medium-v2 and hopper-expert-v2 concatenated by the
# loader, episode boundaries kept (D4RL's own hopper-medium-expert was medium-replay + expert when the
# paper was written: the "(a)").
# source=local / local-small: plas-collect's medium and expert files, concatenated the same way.
defaults:
  - base/hopper
  - _self_
dataset:
  level: medium-expert-b
  sources:                   # read and concatenated in this order
    - {name: hopper-medium, d4rl_file: hopper_medium-v2.hdf5}
    - {name: hopper-expert, d4rl_file: hopper_expert-v2.hdf5}
