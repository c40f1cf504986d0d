# @package _global_
# Tables 4-5 (appendix B): the 24 other D4RL datasets (maze2d, antmaze, adroit, kitchen) x max latent
# action in {0.5, 1, 2} x 3 seeds = 216 jobs; the tables report, per dataset, the best max latent action
# (by mean final normalised score over the seeds): `plas-sweep summary outputs/sweeps/tables4-5` prints it.
#   list:  plas -m +sweep=tables4-5 hydra/launcher=list
hydra:
  sweeper:
    params:
      dataset: >-
        maze2d-umaze,maze2d-medium,maze2d-large,
        antmaze-umaze,antmaze-umaze-diverse,antmaze-medium-play,antmaze-medium-diverse,
        antmaze-large-play,antmaze-large-diverse,
        pen-human,hammer-human,door-human,relocate-human,
        pen-cloned,hammer-cloned,door-cloned,relocate-cloned,
        pen-expert,hammer-expert,door-expert,relocate-expert,
        kitchen-complete,kitchen-partial,kitchen-mixed
      max_latent_action: mla0.5,mla1,mla2
      seed: 0,1,2
  sweep:
    dir: outputs/sweeps/tables4-5/${plas.sweep_digest:}  # fixed, one tree per shared settings (figure6.yaml)
    subdir: ${dataset.name}/${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        # one directory level per setting (<dataset>/max_latent_action=mla2/seed=0): readable, and no
        # file-name length limit however many settings are added on the command line
        item_sep: /
        exclude_keys: [sweep, dataset, source, dataset.path]  # dataset, source: in the folder name above
