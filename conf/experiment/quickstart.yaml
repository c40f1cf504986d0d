# @package _global_
# The README's main command: `plas experiment=quickstart`. Trains both phases briefly on the dataset shipped with
# plas (conf/dataset/quickstart.yaml: nothing downloaded or collected), evaluates, and ends with the policy, the
# decoder baseline and the data's behaviour side by side. Max latent action 0.5: the paper's best for
# medium-replay data (Figure 6); the README's table (docs/quickstart/make.py) shows seeds 0, 1 and 2.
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
