# @package _global_
# The paper's halfcheetah-medium-expert(b) from files made on this machine: medium and expert concatenated by
# the loader (episode boundaries kept). First run
#   plas-collect env=halfcheetah level=medium && plas-collect env=halfcheetah level=expert
defaults:
  - halfcheetah-medium-expert
  - _self_
dataset:
  name: halfcheetah-medium-expert-b-local
  path: null
  d4rl_file: null
  sources:
    - {name: halfcheetah-medium-local, path: "${data_dir}/halfcheetah-medium.hdf5", d4rl_file: null}
    - {name: halfcheetah-expert-local, path: "${data_dir}/halfcheetah-expert.hdf5", d4rl_file: null}
