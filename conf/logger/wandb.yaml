# A Weights & Biases run per plas run, offline by default (files in wandb/ of the run directory; `wandb sync`
# uploads them); logger.wandb.mode=online logs live. A sweep's jobs form one W&B group.
# Settings: plas/config.py's WandbConfig; docs/TRACKING.md.
wandb:
  enabled: true
