# @package _global_
# The paper's sizes for MuJoCo datasets: CVAE (750, 750); actor, critics, perturbation (400, 300).
cvae:
  hidden: [750, 750]
policy:
  hidden: [400, 300]
perturbation:
  hidden: [400, 300]
