# @package _global_
# Max latent action 2 (Figure 6 axis).
policy:
  max_latent_action: 2.0
