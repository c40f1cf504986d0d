# @package _global_
# Tables 2-3 (appendix B): the 13 MuJoCo datasets x {Latent, Latent+P} x 3 seeds = 78 jobs.
# hopper-medium-expert is D4RL's file (the paper's "(a)"), hopper-medium-expert-b the paper's (b).
# Latent = perturbation=eps0; Latent+P = perturbation=eps0.05 (the paper does not state its epsilon;
# 0.05 is what the original code's README used). Max latent action is each dataset's default.
#   list:  plas -m +sweep=tables2-3 hydra/launcher=list
#   on plas-collect's files instead of D4RL's: plas -m +sweep=tables2-3 source=local (runs record
#   <dataset>-local, never pooled with D4RL's; docs/DATASETS.md)
hydra:
  sweeper:
    params:
      dataset: halfcheetah-random,halfcheetah-medium,halfcheetah-medium-replay,halfcheetah-medium-expert,hopper-random,hopper-medium,hopper-medium-replay,hopper-medium-expert-b,walker2d-random,walker2d-medium,walker2d-medium-replay,walker2d-medium-expert,hopper-medium-expert
      perturbation: eps0,eps0.05
      seed: 0,1,2
  sweep:
    dir: outputs/sweeps/tables2-3/${plas.sweep_digest:}  # fixed, one tree per shared settings (figure6.yaml)
    subdir: ${dataset.name}/${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        # one directory level per setting (<dataset>/max_latent_action=mla2/seed=0): readable, and no
        # file-name length limit however many settings are added on the command line
        item_sep: /
        exclude_keys: [sweep, dataset, source, dataset.path]  # dataset, source: in the folder name above
