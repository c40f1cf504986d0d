"""`hydra/launcher=list`: a dry-run launcher that prints the jobs a multirun would run (count, overrides,
resolved settings, run directory and whether it already completed) and runs nothing."""

# ruff: noqa: UP006, UP035, UP045 - OmegaConf's structured configs and Hydra's plugin scanner need typing's
# Optional/List/Dict (and no `from __future__ import annotations`).


import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


@dataclass
class ListLauncherConf:
    _target_: str = "hydra_plugins.plas_sweeps.list_launcher.ListLauncher"
    # also write the job list as JSON (one object per job) to this file
    json: Optional[str] = None


ConfigStore.instance().store(group="hydra/launcher", name="list", node=ListLauncherConf, provider="plas")


def job_settings(cfg: DictConfig) -> dict:
    """The settings the appendix varies, as the composed job config resolves them (dataset files may set
    their own max latent action or network)."""
    # Lazy on purpose: Hydra imports every plugin under hydra_plugins/ when any app starts, and plas.train
    # pulls in torch (through plas.utils); plas is imported only when this launcher is used.
    from plas.train.completion import completed

    run_dir = Path(str(cfg.hydra.sweep.dir)) / str(cfg.hydra.sweep.subdir)
    return {
        "dataset": str(cfg.dataset.name), "seed": int(cfg.seed),
        "max_latent_action": float(cfg.policy.max_latent_action), "epsilon": float(cfg.perturbation.epsilon),
        "cvae_hidden": list(cfg.cvae.hidden), "cvae_steps": int(cfg.cvae.steps),
        "policy_steps": int(cfg.policy.steps), "run_dir": str(run_dir),
        "completed": completed(run_dir) is not None,
    }


class ListLauncher(Launcher):
    def __init__(self, json: Optional[str] = None) -> None:  # noqa: A002 - the config key's name
        self.json_path = json
        self.config: Optional[DictConfig] = None
        self.hydra_context: Optional[HydraContext] = None
        self.listed: List[dict] = []

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context = config, hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and self.hydra_context is not None
        returns = []
        for i, overrides in enumerate(job_overrides):
            cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            OmegaConf.set_struct(cfg, False)
            cfg.hydra.job.num = initial_job_idx + i
            row = {"num": initial_job_idx + i, "overrides": list(filter_overrides(overrides)),
                   **job_settings(cfg)}
            self.listed.append(row)
            print(f"#{row['num']:<4d} {' '.join(row['overrides'])}  ->  "
                  f"max_latent_action={row['max_latent_action']}"
                  f" epsilon={row['epsilon']} cvae={row['cvae_hidden']}"
                  f"{'  [completed]' if row['completed'] else ''}", flush=True)
            ret = JobReturn()
            ret.status, ret.return_value, ret.overrides = JobStatus.COMPLETED, row, list(overrides)
            returns.append(ret)
        done = sum(r["completed"] for r in self.listed)
        cvaes = len({(r["dataset"], r["seed"], tuple(r["cvae_hidden"]), r["cvae_steps"])
                     for r in self.listed})
        print(f"{len(self.listed)} jobs ({done} already completed), {cvaes} distinct CVAEs, in "
              f"{self.config.hydra.sweep.dir}; nothing was run", flush=True)
        if self.json_path:
            Path(self.json_path).write_text(json.dumps(self.listed, indent=1))
        self._remove_empty_sweep_dir()
        return returns

    def _remove_empty_sweep_dir(self) -> None:
        """The sweeper writes multirun.yaml before launching; a listing should leave nothing behind."""
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        if sweep_dir.is_dir() and [p.name for p in sweep_dir.iterdir()] == ["multirun.yaml"]:
            (sweep_dir / "multirun.yaml").unlink()
            try:
                sweep_dir.rmdir()
            except OSError:
                pass
