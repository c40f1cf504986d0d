# @package _global_
# A few steps of everything with tiny networks: for smoke tests and debugging a new dataset.
# Combine with a dataset: `plas experiment=debug dataset=hopper-medium dataset.path=...`.
cvae:
  hidden: [32, 32]
  steps: 50
  batch_size: 32
policy:
  hidden: [32, 32]
  steps: 50
  batch_size: 32
perturbation:
  hidden: [32, 32]
eval:
  every: 25
  episodes: 2
  last_k: 2
log:
  every: 10
checkpoint:
  every: 25
device: cpu
