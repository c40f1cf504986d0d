# @package _global_
# The robot experiment: two hidden layers of 64 in every network.
cvae:
  hidden: [64, 64]
policy:
  hidden: [64, 64]
perturbation:
  hidden: [64, 64]
