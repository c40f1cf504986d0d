# @package _global_
# An Optuna search over max latent action for one dataset and seed (default: a continuous range), maximising
# the final normalised score; trials report every evaluation and the median pruner stops bad ones early.
#   plas -m +sweep=optuna-mla dataset=hopper-medium seed=0
#   the paper's discrete values:  ... hydra/sweeper/sampler=grid 'policy.max_latent_action=choice(0.5,1,2,3)'
#   several workers / machines:   ... hydra.sweeper.storage=postgresql://user@host/optuna  (run it N times)
#   each trial on seeds 0, 1, 2:  ... hydra.sweeper.seeds_per_trial=3 [hydra.sweeper.objective_aggregate=lcb]
#     (one batched process per trial, a run directory per seed; study mla-<dataset>-seeds0-2-<digest>)
# Re-running the same command continues the study (same name and storage) up to n_trials. The name ends with
# the digest of the settings the trials share (everything but the searched keys: plas.config.sweep_digest),
# so a search with other settings (experiment=debug, policy.steps=50) is another study in another directory.
defaults:
  - override /hydra/sweeper: plas_optuna

hydra:
  sweeper:
    study_name: mla-${dataset.name}-${plas.seeds_label:${seed},${hydra.sweeper.seeds_per_trial}}-${plas.sweep_digest:}
    objective: final_normalized_score
    direction: maximize
    n_trials: 20
    n_jobs: 1
    seeds_per_trial: 1
    objective_aggregate: mean
    confidence: 0.9
    params:
      policy.max_latent_action: interval(0.25, 3.0)
  sweep:
    # fixed per study, so the SQLite file (optuna.db here) and the trial directories are found again
    dir: outputs/optuna/${hydra.sweeper.study_name}
