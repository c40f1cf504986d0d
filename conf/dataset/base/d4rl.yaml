# @package _global_
# What every D4RL dataset shares (the other keys' defaults are the schema's: plas/config.py). A dataset file
# says only what is its own: its env family (base/<env>.yaml, which includes this file), its level, its D4RL
# file and its paper settings (network, max latent action). Where the data is read from is the source group
# (conf/source): D4RL's files by default, or the copies plas-collect makes (source=local, source=local-small).
defaults:
  - _self_
  - /source: d4rl            # after the keys below: a source sets the name runs record and the file read
dataset:
  name: ${dataset.env}-${dataset.level}   # the name runs record (source=local: <env>-<level>-local)
  env: ???                   # the env family (base/<env>.yaml): hopper, antmaze, door, ...
  level: ???                 # the dataset within the family: medium-replay, umaze-diverse, cloned, ...
  env_id: ???
  max_episode_steps: ???     # D4RL's step limit in the env
  obs_dim: ???
  action_dim: ???
