seed: 1
device: auto
flush_denormals: true
cvae:
  hidden:
  - 750
  - 750
  size_rule: appendix
  lr: 0.0001
  steps: 100000
  batch_size: 100
  kl_weight: 0.5
  latent_dim: null
  precision: fp32
  impl: fast
  cuda_graph: auto
policy:
  hidden:
  - 400
  - 300
  actor_lr: 0.0001
  critic_lr: 0.001
  steps: 100000
  batch_size: 100
  tau: 0.005
  lmbda: 1.0
  discount: 0.99
  max_latent_action: 0.5
  precision: fp32
  impl: fast
  cuda_graph: auto
perturbation:
  epsilon: 0.05
  hidden:
  - 400
  - 300
dataset:
  name: ${dataset.env}-${dataset.level}-local
  env: hopper
  level: medium-replay
  source: local
  env_id: Hopper-v5
  path: ${data_dir}/{name}.hdf5
  d4rl_file: hopper_medium_replay-v2.hdf5
  minari_id: null
  hdf5_mismatch: null
  sources: null
  transitions: qlearning
  max_episode_steps: 1000
  max_action: 1.0
  clip_actions: false
  obs_dim: 11
  action_dim: 3
  ref_min_score: null
  ref_max_score: null
  generate: null
eval:
  every: 5000
  episodes: 10
  last_k: 10
log:
  every: 1000
checkpoint:
  every: 5000
logger:
  group: null
  tensorboard:
    enabled: false
    dir: null
  mlflow:
    enabled: false
    tracking_uri: null
    experiment: null
  wandb:
    enabled: false
    mode: offline
    project: plas
    entity: null
    dir: null
cvae_cache_dir: ${oc.env:PLAS_CVAE_CACHE,outputs/cvae_cache}
data_dir: ${oc.env:PLAS_DATA_DIR,outputs/datasets}
cvae_lock_timeout: null
