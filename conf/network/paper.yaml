# @package _global_
# The paper's sizes for MuJoCo datasets: CVAE (750, 750); actor, critics, perturbation (400, 300). They are the
# schema's defaults (plas/config.py: cvae.hidden, policy.hidden, perturbation.hidden), which this option
# selects: `network=paper` after a dataset or experiment that chose another size.
