# PLAS run configuration. The schema (plas/config.py: `plas_schema`, the first entry below) holds every key,
# its type, its check, its doc line and its default (the paper's MuJoCo hyper-parameters, appendix A); this file
# and its groups hold only values: the groups' choices, what differs, Hydra's settings and the paths below.
# `python -m plas.config` lists every setting.
defaults:
  - plas_schema
  - _self_
  - network: paper
  - max_latent_action: mla2
  - perturbation: eps0
  - dataset: hopper-medium   # after the groups it may override (medium-replay -> small CVAE, ...)
  - experiment: null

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
  callbacks:
    composed:   # until the run starts, Hydra's errors are reported by `plas` in one line (plas/cli/train.py)
      _target_: plas.cli.train.ComposingDone
