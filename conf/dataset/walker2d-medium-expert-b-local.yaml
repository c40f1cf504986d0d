# @package _global_
# The paper's walker2d-medium-expert(b) from files made on this machine: medium and expert concatenated by
# the loader (episode boundaries kept). First run
#   plas-collect env=walker2d level=medium && plas-collect env=walker2d level=expert
defaults:
  - walker2d-medium-expert
  - _self_
dataset:
  name: walker2d-medium-expert-b-local
  path: null
  d4rl_file: null
  sources:
    - {name: walker2d-medium-local, path: "${data_dir}/walker2d-medium.hdf5", d4rl_file: null}
    - {name: walker2d-expert-local, path: "${data_dir}/walker2d-expert.hdf5", d4rl_file: null}
