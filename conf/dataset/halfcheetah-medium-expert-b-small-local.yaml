# @package _global_
# The paper's halfcheetah-medium-expert(b) from files made on this machine: medium and expert concatenated by
# the loader (episode boundaries kept). First run
#   plas-collect env=halfcheetah level=medium size=small && plas-collect env=halfcheetah level=expert size=small
defaults:
  - halfcheetah-medium-expert
  - _self_
dataset:
  name: halfcheetah-medium-expert-b-small-local
  path: null
  d4rl_file: null
  sources:
    - {name: halfcheetah-medium-small-local, path: "${data_dir}/halfcheetah-medium-small.hdf5", d4rl_file: null}
    - {name: halfcheetah-expert-small-local, path: "${data_dir}/halfcheetah-expert-small.hdf5", d4rl_file: null}
