# @package _global_
# Figure 6 (appendix C): max latent action in {0.5, 1, 2, 3} over the MuJoCo datasets, 3 seeds:
# 4 x 12 x 3 = 144 jobs. hopper's medium-expert is the paper's (b) (medium + expert), as the appendix
# states for all its experiments after Table 3. The perturbation layer is off (Latent).
#   list:  plas -m +sweep=figure6 hydra/launcher=list
#   on plas-collect's files instead of D4RL's: plas -m +sweep=figure6 source=local (runs record
#   <dataset>-local, never pooled with D4RL's; docs/DATASETS.md)
#   run:   plas -m +sweep=figure6 hydra/launcher=joblib hydra.launcher.n_jobs=4
# Jobs that differ only in max latent action share one CVAE per (dataset, seed): 36 CVAE trainings.
hydra:
  sweeper:
    params:
      dataset: halfcheetah-random,halfcheetah-medium,halfcheetah-medium-replay,halfcheetah-medium-expert,hopper-random,hopper-medium,hopper-medium-replay,hopper-medium-expert-b,walker2d-random,walker2d-medium,walker2d-medium-replay,walker2d-medium-expert
      max_latent_action: mla0.5,mla1,mla2,mla3
      seed: 0,1,2
  sweep:
    # Fixed, not time-stamped: re-running the command skips completed jobs and resumes interrupted ones.
    # The last level is the digest of the settings the jobs share (plas.config.sweep_digest: everything
    # but the axes), so a debug or short run of this sweep (experiment=debug, policy.steps=50) gets its
    # own tree and a narrowed one (dataset=hopper-medium seed=0) this one.
    dir: outputs/sweeps/figure6/${plas.sweep_digest:}
    subdir: ${dataset.name}/${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        # one directory level per setting (<dataset>/max_latent_action=mla2/seed=0): readable, and no
        # file-name length limit however many settings are added on the command line
        item_sep: /
        exclude_keys: [sweep, dataset, source, dataset.path]  # dataset, source: in the folder name above
