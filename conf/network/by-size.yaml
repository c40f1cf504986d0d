# @package _global_
# The appendix's rule, applied to the data's size when it is loaded: CVAE (750, 750) for datasets of 1e6
# transitions or more, (128, 128) below them (cvae.size_rule; the run prints and records the width it used);
# actor and critics (400, 300) as in the paper.
cvae:
  size_rule: appendix
policy:
  hidden: [400, 300]
perturbation:
  hidden: [400, 300]
