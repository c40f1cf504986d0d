# @package _global_
# The README's main command: `plas experiment=quickstart`. Makes a small Hopper dataset on first use
# (nothing downloaded), trains both phases briefly, evaluates, and prints where the results are.
defaults:
  - override /dataset: quickstart
  - override /network: small

cvae:
  steps: 5000
policy:
  steps: 5000
eval:
  every: 1000
  episodes: 5
  last_k: 3
log:
  every: 500
checkpoint:
  every: 2500

hydra:
  run:
    dir: outputs/quickstart/${now:%Y-%m-%d_%H-%M-%S}
