# A Slurm preset for PLAS jobs: `plas -m +sweep=figure6 hydra/launcher=slurm hydra.launcher.partition=...`.
# Hydra's submitit_slurm launcher with sizes for one PLAS run on CPUs (for a GPU: hydra/launcher=slurm_gpu).
# Inside a job plas answers Slurm's signals (plas.sweeps.submitit_job): SIGTERM (pre-emption, scontrol requeue,
# scancel, the time limit) stops the run at the end of the step in progress and checkpoints it; the warning
# submitit asks Slurm for (SIGUSR2, signal_delay_s before the time limit) does the same, then submitit re-queues
# the job (up to max_num_timeout times for a time-out), which resumes from that step. A job whose summary.json
# says completed is skipped. docs/SWEEPS.md, "On Slurm".
defaults:
  - submitit_slurm
  - _self_

timeout_min: 720          # 5e5 + 5e5 steps at paper sizes take a few hours on a few CPU cores
cpus_per_task: 4
tasks_per_node: 1
mem_gb: 16
nodes: 1
array_parallelism: 64     # how many jobs of the array run at once
signal_delay_s: 120       # the warning (SIGUSR2) this long before the time limit: a step, an evaluation, a save
max_num_timeout: 3        # re-queued after a time-out up to this many times
additional_parameters:
  requeue: true           # a pre-empted job (or one on a failed node) goes back to the queue, also where
                          # the cluster's default (JobRequeue) is not to
setup:
  - export OMP_NUM_THREADS=${hydra.launcher.cpus_per_task}
