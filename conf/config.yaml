# PLAS run configuration. The base values are the paper's MuJoCo hyper-parameters (appendix A);
# dataset files, the network / max_latent_action / perturbation groups and experiment presets
# override them. This file and its groups are the only source of defaults: the code has none.
defaults:
  - _self_
  - network: paper
  - max_latent_action: mla2
  - perturbation: eps0
  - dataset: hopper-medium   # after the groups it may override (medium-replay -> small CVAE, ...)
  - experiment: null

seed: 0
device: auto            # auto | cpu | cuda (auto = cuda when available)
flush_denormals: true   # CPU kernels treat subnormal floats (< 1.2e-38) as 0: CVAE 1.6x, policy 1.2x faster by step 20k (BENCHMARKS.md)

cvae:
  hidden: ???           # set by the network group
  lr: 1.0e-4
  steps: 500000
  batch_size: 100
  kl_weight: 0.5
  latent_dim: null      # null = 2 * action_dim
  precision: fp32       # fp32 | bf16 (opt-in reduced-precision matmuls; BENCHMARKS.md)
  impl: fast            # fast (hand-written, plas.algo.fast) | reference (the readable plas.algo.plas)

policy:
  hidden: ???           # actor and critics; set by the network group
  actor_lr: 1.0e-4
  critic_lr: 1.0e-3
  steps: 500000
  batch_size: 100
  tau: 0.005
  lmbda: 1.0            # 1 = plain clipped double Q (the paper's MuJoCo runs)
  discount: 0.99
  max_latent_action: ???  # set by the max_latent_action group
  precision: fp32       # fp32 | bf16 (opt-in reduced-precision matmuls; BENCHMARKS.md)
  impl: fast            # fast (hand-written, plas.algo.fast) | reference (the readable plas.algo.plas)

perturbation:
  epsilon: ???          # 0 disables the layer (Latent); > 0 is Latent+P
  hidden: ???

eval:
  every: 5000           # policy steps between evaluations
  episodes: 10
  last_k: 10            # summary also reports the mean of the last k evaluations

log:
  every: 1000           # steps between training-log rows (losses) and divergence checks

checkpoint:
  every: 50000          # policy steps between checkpoints (resume after interruption)

# Trained CVAEs are cached here, keyed by (dataset content, CVAE settings, seed). Relative paths are
# taken from the directory plas was launched in.
cvae_cache_dir: ${oc.env:PLAS_CVAE_CACHE,outputs/cvae_cache}
# Datasets that plas makes itself (e.g. the quickstart's) go here.
data_dir: ${oc.env:PLAS_DATA_DIR,outputs/datasets}

hydra:
  run:
    dir: outputs/runs/${dataset.name}/${now:%Y-%m-%d_%H-%M-%S}_seed${seed}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
