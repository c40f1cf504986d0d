# @package _global_
# The original PLAS code's MuJoCo settings where they differ from the appendix (docs/DEPARTURES.md): its
# main.py passes no lmbda, so the class default 0.75 ran, not the appendix's 1; it evaluated every 1000
# steps. Compose it with a dataset: `plas dataset=hopper-medium experiment=original-code`.
policy:
  lmbda: 0.75
eval:
  every: 1000
