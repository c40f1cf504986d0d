"""`hydra/sweeper=plas_optuna`: an Optuna (5.x) search as a Hydra sweeper; trials run on any Hydra launcher,
report their evaluations to the study and are pruned; SQLite or any SQLAlchemy URL; resumable; multi-worker.
The logic is in plas/sweeps/search.py; this module is the plugin shell and its configuration."""

# ruff: noqa: UP006, UP035, UP045 - OmegaConf's structured configs and Hydra's plugin scanner need typing's
# Optional/List/Dict (and no `from __future__ import annotations`).

import sys
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from hydra.core.plugins import Plugins
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import MISSING, DictConfig


@dataclass
class PlasOptunaSweeperConf:
    _target_: str = "hydra_plugins.plas_optuna_sweeper.optuna_sweeper.PlasOptunaSweeper"
    defaults: List[Any] = field(default_factory=lambda: [{"sampler": "tpe"}, {"pruner": "median"}])
    # Study name and storage together identify the study: the same pair continues it (resume, more workers).
    # The default ends with the digest of the settings the trials share (plas.config.sweep_digest); a study
    # continued with other settings or another objective is refused (plas/sweeps/search.py).
    study_name: str = "plas-${plas.sweep_digest:}"
    # null = SQLite file optuna.db in hydra.sweep.dir; or any SQLAlchemy URL (postgresql://user@host/db)
    storage: Optional[str] = None
    direction: str = "maximize"
    # a summary.json key: final_normalized_score, last_k_normalized_score, final_return, last_k_return
    objective: str = "final_normalized_score"
    # K: each trial trains its configuration on the seeds seed, seed + 1, ..., seed + K - 1 (the same for
    # every trial: paired, recorded in the study) as the members of one batched process (plas.train.batched),
    # each member an ordinary run directory trial-NNNN/seed=S; 1 = a trial is one run in trial-NNNN (as
    # before)
    seeds_per_trial: int = 1
    # with K > 1, what the trial reports (each evaluation, for the pruner) and is judged by: the members'
    # mean, or lcb, the one-sided Student-t bound at `confidence` (plas/sweeps/aggregate.py; needs scipy)
    objective_aggregate: str = "mean"
    confidence: float = 0.9
    # the study's target number of finished trials (COMPLETE, PRUNED, FAIL), all workers together
    n_trials: int = 20
    # trials launched together (one launcher batch); with joblib/submitit they run in parallel
    n_jobs: int = 1
    # search space in Hydra's sweep syntax, e.g. {policy.max_latent_action: "interval(0.25, 3.0)"}
    params: Dict[str, str] = field(default_factory=dict)
    sampler: Any = MISSING
    pruner: Any = MISSING
    # seconds between the sweeper's heartbeats for its running trials; null disables stale-trial detection
    heartbeat_interval: Optional[int] = 30
    grace_period: Optional[int] = None  # null = Optuna's default (2 x heartbeat_interval)
    # a trial whose worker died is re-run (in the same directory, resuming its checkpoint) up to this often
    max_retries: int = 2
    # set by the sweeper for each trial's job (the job reports to this trial); leave null
    trial_id: Optional[int] = None


cs = ConfigStore.instance()
cs.store(group="hydra/sweeper", name="plas_optuna", node=PlasOptunaSweeperConf, provider="plas")
# Samplers and pruners as config groups: hydra/sweeper/sampler=grid, hydra/sweeper/pruner=hyperband.
for name, node in {
    "tpe": {"name": "tpe", "seed": None, "n_startup_trials": 10},
    "random": {"name": "random", "seed": None},
    "grid": {"name": "grid", "seed": None},  # the search space must be choice(...) values
}.items():
    cs.store(group="hydra/sweeper/sampler", name=name, node=node, provider="plas")
# Pruner steps are evaluation indices (1, 2, ...). Warm-up: no trial is judged before its WARMUP_EVALS-th
# evaluation (Optuna prunes from step n_warmup_steps / min_resource on), and the median and percentile pruners
# judge only once 5 trials have completed: early scores of the policy phase are noisy (docs/SWEEPS.md).
WARMUP_EVALS = 5
for name, node in {
    "median": {"name": "median", "n_startup_trials": 5, "n_warmup_steps": WARMUP_EVALS, "interval_steps": 1},
    "percentile": {"name": "percentile", "percentile": 25.0, "n_startup_trials": 5,
                   "n_warmup_steps": WARMUP_EVALS, "interval_steps": 1},
    "hyperband": {"name": "hyperband", "min_resource": WARMUP_EVALS, "max_resource": "auto",
                  "reduction_factor": 3},
    "successive_halving": {"name": "successive_halving", "min_resource": WARMUP_EVALS, "reduction_factor": 3},
    "threshold": {"name": "threshold", "lower": None, "upper": None, "n_warmup_steps": WARMUP_EVALS},
    "none": {"name": "nop"},
}.items():
    cs.store(group="hydra/sweeper/pruner", name=name, node=node, provider="plas")


class PlasOptunaSweeper(Sweeper):
    def __init__(self, **settings: Any) -> None:
        for key, value in settings.items():
            setattr(self, key, value)
        self.config: Optional[DictConfig] = None
        self.launcher = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config = config
        self.hydra_context = hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: List[str]) -> Any:
        # Lazy on purpose: Hydra imports every plugin under hydra_plugins/ when any app starts; plas (and
        # with it torch and optuna) is imported only when this sweeper runs.
        from plas.sweeps.search import Search, SearchError

        try:
            return Search(self, arguments).run()
        except SearchError as e:  # a bad search setting (or a driver not installed): one line, exit code 2
            print(f"plas: error: {e}", file=sys.stderr)
            sys.exit(2)
