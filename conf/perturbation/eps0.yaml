# @package _global_
# Max perturbation epsilon 0 (Figure 7 axis): no perturbation layer, the schema's default (plas/config.py:
# perturbation.epsilon), which this option selects.
