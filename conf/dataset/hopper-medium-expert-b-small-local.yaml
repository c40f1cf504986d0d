# @package _global_
# The paper's hopper-medium-expert(b) from files made on this machine: medium and expert concatenated by
# the loader (episode boundaries kept). First run
#   plas-collect env=hopper level=medium size=small && plas-collect env=hopper level=expert size=small
defaults:
  - hopper-medium-expert-b
  - _self_
dataset:
  name: hopper-medium-expert-b-small-local
  path: null
  d4rl_file: null
  sources:
    - {name: hopper-medium-small-local, path: "${data_dir}/hopper-medium-small.hdf5", d4rl_file: null}
    - {name: hopper-expert-small-local, path: "${data_dir}/hopper-expert-small.hdf5", d4rl_file: null}
