# The run directory's own files only (eval.csv, train_log.jsonl, summary.json: docs/OUTPUTS.md), which every run
# writes whatever the logger group says. The default; other options add a tracker: logger=tensorboard,
# logger=mlflow, logger=wandb, several at once with logger=[tensorboard,wandb] (docs/TRACKING.md).
