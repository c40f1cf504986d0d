# @package _global_
# The quickstart's dataset, shipped with plas (8 MB, nothing to download or collect): a small medium-replay-style
# Hopper-v5 file made with D4RL's recipe, the whole replay buffer of a brief (40,000-step) stable-baselines3 SAC
# run, in D4RL's layout. Made under the locked installs (requirements/lock.txt) by
#   plas-collect env=hopper level=medium-replay seed=0 'agent.net_arch=[64,64]' agent.learning_starts=1000
#     eval.every=2000 eval.episodes=3 checkpoint.every=2000 medium.max_steps=40000 medium.at_budget=use
#     out=hopper-quickstart-replay-40k.hdf5
# (40,000 SAC steps stopped short of D4RL's medium return: the data at that budget is the "medium point");
# its fingerprints: plas/data/shipped/hopper-quickstart-replay-40k.json (tests/test_quickstart_data.py, slow,
# makes it again and compares them).
defaults:
  - /source: d4rl            # the file named here
  - _self_
dataset:
  name: hopper-quickstart-replay-40k
  env_id: Hopper-v5
  path: pkg://plas/data/shipped/hopper-quickstart-replay-40k.hdf5
  max_episode_steps: 1000
  obs_dim: 11
  action_dim: 3
  ref_min_score: -20.272305  # D4RL's hopper reference returns
  ref_max_score: 3234.3
