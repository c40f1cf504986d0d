# @package _global_
# The paper's walker2d-medium-expert(b) from files made on this machine: medium and expert concatenated by
# the loader (episode boundaries kept). First run
#   plas-collect env=walker2d level=medium size=small && plas-collect env=walker2d level=expert size=small
defaults:
  - walker2d-medium-expert
  - _self_
dataset:
  name: walker2d-medium-expert-b-small-local
  path: null
  d4rl_file: null
  sources:
    - {name: walker2d-medium-small-local, path: "${data_dir}/walker2d-medium-small.hdf5", d4rl_file: null}
    - {name: walker2d-expert-small-local, path: "${data_dir}/walker2d-expert-small.hdf5", d4rl_file: null}
