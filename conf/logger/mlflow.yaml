# An MLflow run per plas run; by default in the file store mlruns/ of the sweep's directory (a single run: of its
# run directory), one experiment per sweep. Any server or database: logger.mlflow.tracking_uri=...
# Settings: plas/config.py's MLflowConfig; docs/TRACKING.md.
mlflow:
  enabled: true
