# @package _global_
# Template for your own data: a D4RL-layout HDF5 file with no simulator to evaluate in.
# Use:  plas dataset=my-robot-task dataset.path=/data/robot.hdf5 experiment=robot
# Copy this file to conf/dataset/<name>.yaml for a dataset of your own (python -m plas.config lists every
# dataset.* setting).
defaults:
  - /source: d4rl            # the file named here (source=local is for plas-collect's datasets only)
  - _self_
dataset:
  name: my-robot-task
  env_id: null               # no Gymnasium env: training only, no evaluation
  path: ???                  # required: dataset.path=/path/to/file.hdf5
  transitions: qlearning     # qlearning (D4RL's qlearning_dataset) | next_observations
  max_episode_steps: 70      # the paper's robot episodes (appendix F)
  max_action: 1.0
  obs_dim: null              # null = taken from the file
  action_dim: null
  ref_min_score: null        # set both to report normalised scores
  ref_max_score: null
