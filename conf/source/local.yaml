# @package _global_
# A D4RL MuJoCo dataset (hopper, halfcheetah, walker2d) as made on this machine with D4RL's recipe, in place
# of D4RL's file (docs/DATASETS.md):
#   plas-collect env=hopper level=medium-replay        # writes ${data_dir}/hopper-medium-replay.hdf5
#   plas dataset=hopper-medium-replay source=local     # reads it
# Each file read is ${data_dir}/<name>.hdf5, the name plas-collect gives it: plas puts the dataset's D4RL name
# (hopper-medium-replay) in place of {name}, or for medium-expert-b each of its sources' (hopper-medium,
# hopper-expert). The dataset's paper settings (network, max latent action) still apply: it is the same data.
# Runs record the dataset as <env>-<level>-local, so analysis never pools them with runs on D4RL's files.
dataset:
  source: local
  name: ${dataset.env}-${dataset.level}-local
  path: ${data_dir}/{name}.hdf5
