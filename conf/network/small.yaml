# @package _global_
# For datasets under 1e6 transitions (the medium-replay ones): CVAE (128, 128) against over-fitting.
cvae:
  hidden: [128, 128]
policy:
  hidden: [400, 300]
perturbation:
  hidden: [400, 300]
