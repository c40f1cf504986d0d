# @package _global_
# Max latent action 1 (Figure 6 axis).
policy:
  max_latent_action: 1.0
