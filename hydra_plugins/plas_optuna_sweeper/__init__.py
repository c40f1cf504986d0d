"""The plas Optuna sweeper plugin (`hydra/sweeper=plas_optuna`)."""
