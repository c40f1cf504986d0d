# @package _global_
# As source=local (conf/source/local.yaml), with the small files plas-collect makes for quick work:
#   plas-collect env=hopper level=medium size=small     # writes ${data_dir}/hopper-medium-small.hdf5
#   plas dataset=hopper-medium source=local-small       # reads it
# For medium-expert-b: <env>-medium-small.hdf5 and <env>-expert-small.hdf5. medium-replay has no small file
# (its size is the SAC run's replay buffer, whatever `size` says): use source=local. Runs record the dataset
# as <env>-<level>-small-local.
dataset:
  source: local-small
  name: ${dataset.env}-${dataset.level}-small-local
  path: ${data_dir}/{name}-small.hdf5
