# @package _global_
# Max latent action 3 (Figure 6 axis).
policy:
  max_latent_action: 3.0
