# @package _global_
# The appendix's robot hyper-parameters (appendix A): 64-unit networks, lrs 3e-4 / 3e-4 / 1e-4,
# 15000 CVAE steps, batch 256, lmbda 0.75, max latent action 2. Policy steps are not stated in the
# paper: they stay a setting (policy.steps), here 1e5.
defaults:
  - override /network: robot
  - override /max_latent_action: mla2

cvae:
  lr: 1.0e-4
  steps: 15000
  batch_size: 256
policy:
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  steps: 100000
  batch_size: 256
  lmbda: 0.75
  tau: 0.005
