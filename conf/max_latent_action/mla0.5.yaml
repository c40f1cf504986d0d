# @package _global_
# Max latent action 0.5 (Figure 6 axis).
policy:
  max_latent_action: 0.5
