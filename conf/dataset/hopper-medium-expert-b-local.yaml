# @package _global_
# The paper's hopper-medium-expert(b) from files made on this machine: medium and expert concatenated by
# the loader (episode boundaries kept). First run
#   plas-collect env=hopper level=medium && plas-collect env=hopper level=expert
defaults:
  - hopper-medium-expert-b
  - _self_
dataset:
  name: hopper-medium-expert-b-local
  path: null
  d4rl_file: null
  sources:
    - {name: hopper-medium-local, path: "${data_dir}/hopper-medium.hdf5", d4rl_file: null}
    - {name: hopper-expert-local, path: "${data_dir}/hopper-expert.hdf5", d4rl_file: null}
