# @package _global_
# Max latent action 2 (Figure 6 axis): the schema's default (plas/config.py: policy.max_latent_action), which
# this option selects.
