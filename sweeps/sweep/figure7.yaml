# @package _global_
# Figure 7 (appendix D): max perturbation epsilon in {0, 0.01, 0.05, 0.1, 0.2, 0.5} over the MuJoCo
# datasets, 3 seeds: 6 x 12 x 3 = 216 jobs (epsilon 0 = Latent, no perturbation layer). Max latent action
# is each dataset's default (0.5 for hopper-medium-replay and halfcheetah-medium-expert, else 2).
#   list:  plas -m +sweep=figure7 hydra/launcher=list
#   on plas-collect's files instead of D4RL's: plas -m +sweep=figure7 source=local (runs record
#   <dataset>-local, never pooled with D4RL's; docs/DATASETS.md)
# Jobs that differ only in epsilon share one CVAE per (dataset, seed): 36 CVAE trainings.
hydra:
  sweeper:
    params:
      dataset: halfcheetah-random,halfcheetah-medium,halfcheetah-medium-replay,halfcheetah-medium-expert,hopper-random,hopper-medium,hopper-medium-replay,hopper-medium-expert-b,walker2d-random,walker2d-medium,walker2d-medium-replay,walker2d-medium-expert
      perturbation: eps0,eps0.01,eps0.05,eps0.1,eps0.2,eps0.5
      seed: 0,1,2
  sweep:
    dir: outputs/sweeps/figure7/${plas.sweep_digest:}  # fixed, one tree per shared settings (figure6.yaml)
    subdir: ${dataset.name}/${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        # one directory level per setting (<dataset>/max_latent_action=mla2/seed=0): readable, and no
        # file-name length limit however many settings are added on the command line
        item_sep: /
        exclude_keys: [sweep, dataset, source, dataset.path]  # dataset, source: in the folder name above
