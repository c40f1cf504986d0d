# A Slurm preset for PLAS jobs: `plas -m +sweep=figure6 hydra/launcher=slurm hydra.launcher.partition=...`.
# Hydra's submitit_slurm launcher with sizes for one PLAS run (CPU; for a GPU add hydra.launcher.gpus_per_node=1).
# On a time-out or pre-emption submitit re-queues the job with the same arguments (up to max_num_timeout times);
# the job then resumes from its own checkpoints, and a job whose summary.json says completed is skipped.
defaults:
  - submitit_slurm
  - _self_

timeout_min: 720          # 5e5 + 5e5 steps at paper sizes take a few hours on a few CPU cores
cpus_per_task: 4
tasks_per_node: 1
mem_gb: 16
nodes: 1
array_parallelism: 64     # how many jobs of the array run at once
max_num_timeout: 3
setup:
  - export OMP_NUM_THREADS=${hydra.launcher.cpus_per_task}
