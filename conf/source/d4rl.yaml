# @package _global_
# Where a dataset's data is read from: `plas dataset=NAME source=d4rl|local|local-small`. This one is the
# default: the data the dataset file names (D4RL's file, dataset.d4rl_file in $D4RL_DATASET_DIR or
# ~/.d4rl/datasets; a local Minari dataset, dataset.minari_id; or dataset.path). Runs record the dataset's
# own name (hopper-medium-replay). dataset.source keeps the schema's default, d4rl.
