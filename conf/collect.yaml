# plas-collect: make a D4RL-style dataset here with D4RL's recipe (docs/DATASETS.md).
#   plas-collect env=hopper level=medium-replay
#   plas-collect env=walker2d level=medium size=small
# Every key below can be set on the command line (key=value); this file is the only source of defaults.
defaults:
  - _self_
  # Hydra's job logging to the console only: its file (logs/.../collect.log) stayed empty
  - override hydra/job_logging: stdout
env: hopper            # a key of `envs` below
level: medium-replay   # random | medium | medium-replay | expert | medium-expert
size: full             # full (D4RL's sizes) | small (quick work); medium-replay's size is set by training
seed: 0
out: null              # null = ${data_dir}/<env>-<level>[-small].hdf5
data_dir: ${oc.env:PLAS_DATA_DIR,outputs/datasets}      # where datasets go (plas reads the same folder)
work_dir: ${oc.env:PLAS_COLLECT_DIR,outputs/collect}   # SAC runs: checkpoints, behaviour policies
progress: true
max_episode_steps: 1000   # D4RL's locomotion limit; the step at the limit is a time-out

envs:                  # Gymnasium v5 stand-ins for D4RL's v2 envs (same observation/action sizes)
  hopper: {env_id: Hopper-v5}
  halfcheetah: {env_id: HalfCheetah-v5}
  walker2d: {env_id: Walker2d-v5}

sizes:                 # transitions of the rolled-out levels (medium-expert = medium + expert)
  full: {random: 1000000, medium: 1000000, expert: 1000000}
  small: {random: 50000, medium: 50000, expert: 50000}

agent:                 # stable-baselines3 SAC (its defaults; learning_starts as the SB3 zoo's MuJoCo runs)
  net_arch: [256, 256]
  learning_rate: 3.0e-4
  buffer_size: 1000000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  device: cpu
  torch_threads: 1     # small networks run fastest on one thread, and the cores are shared

medium:
  fraction: 0.3333     # medium = evaluation return >= fraction * D4RL's expert reference return (REF_MAX)
  target_return: null  # null = fraction * REF_MAX of the env
  max_steps: 1000000   # SAC step budget for reaching it
  at_budget: error     # error | use (take the policy and replay data at the budget as the medium point)

expert:
  target_return: null  # null = REF_MAX (D4RL's expert reference return)
  max_steps: 1000000   # SAC step budget; the policy at the budget is the expert if the target is not reached

eval:                  # deterministic evaluations of the SAC policy during training
  every: 5000
  episodes: 5

checkpoint:
  every: 20000         # SAC steps (and rollout transitions) between checkpoints, taken at episode ends

hydra:
  run:
    dir: ${work_dir}/logs/${env}-${level}-${now:%Y-%m-%d_%H-%M-%S}
  callbacks:
    composed:   # until the job starts, Hydra's errors are reported in one line; which folders the command makes
      _target_: plas.cli.composing.ComposingDone
  job:
    chdir: false
