# TensorBoard event files in tensorboard/ of each run directory:  tensorboard --logdir outputs/runs
# (a sweep: --logdir its directory). Settings: plas/config.py's TensorBoardConfig; docs/TRACKING.md.
tensorboard:
  enabled: true
