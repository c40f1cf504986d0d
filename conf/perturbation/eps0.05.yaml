# @package _global_
# Max perturbation epsilon 0.05 (Figure 7 axis); 0 = no perturbation layer.
perturbation:
  epsilon: 0.05
