# @package _global_
# The README's main command: `plas experiment=quickstart`. Makes a small Hopper dataset on first use
# (nothing downloaded), trains both phases briefly, evaluates, and ends with the policy, the decoder baseline
# and the data's behaviour side by side. Max latent action 0.5: the paper's best for medium-replay data
# (Figure 6), and here too (README: the policy ends above both on seeds 0, 1 and 2; with 2 it swings).
defaults:
  - override /dataset: quickstart
  - override /network: small
  - override /max_latent_action: mla0.5

cvae:
  steps: 5000
policy:
  steps: 20000
eval:
  every: 1000
  episodes: 5
  last_k: 3
log:
  every: 500
checkpoint:
  every: 5000

hydra:
  run:
    dir: outputs/quickstart/${now:%Y-%m-%d_%H-%M-%S}
