"""Hydra plugins of the plas project: the sweeps/ config root and the `list` (dry-run) launcher."""
