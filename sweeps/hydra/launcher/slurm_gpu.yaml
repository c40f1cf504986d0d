# The `slurm` preset with one GPU per job: `plas -m +sweep=figure6 hydra/launcher=slurm_gpu device=cuda
# hydra.launcher.partition=gpu`. One PLAS run uses one GPU and a few CPU cores (the evaluation's simulator).
defaults:
  - slurm
  - _self_

gpus_per_node: 1
