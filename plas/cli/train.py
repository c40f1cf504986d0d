"""The `plas` command: a Hydra app whose config root is conf/config.yaml; one job = one PLAS run."""

from __future__ import annotations

import shutil
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from plas.cli import fail
from plas.config import CONFIG_DIR, SettingError
from plas.data.sources import behaviour_line
from plas.data.transitions import DatasetError
from plas.sweeps.job import multirun_job
from plas.train.run_dir import OUR_FILES
from plas.train.runner import run


class UserError(Exception):
    """Bad settings or data: reported as one line, before any training."""


def _discard_if_fresh(run_dir: Path) -> None:
    """Hydra creates the run directory before the job starts; if the job is refused before writing anything
    of its own, remove what Hydra put there so a bad command leaves nothing behind."""
    if run_dir.is_dir() and not any((run_dir / name).exists() for name in OUR_FILES):
        shutil.rmtree(run_dir, ignore_errors=True)


def task(cfg: DictConfig, on_eval=None) -> dict:
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    try:
        summary = run(cfg, run_dir, on_eval=on_eval)
    except (SettingError, DatasetError, ValueError) as e:
        if not isinstance(e, (SettingError, DatasetError)) and "setting '" not in str(e):
            raise
        _discard_if_fresh(run_dir)
        if hc.mode == RunMode.MULTIRUN:
            raise UserError(str(e)) from None  # the launcher records the failed job; the sweep goes on
        fail("plas", str(e))
    score = summary.get("final_normalized_score")
    print(f"[plas] {summary['status']}: dataset {summary['dataset']}, final return {summary['final_return']}, "
          f"normalized score {score if score is None else round(score, 2)}; results in {run_dir}", flush=True)
    # the data's own level, from the files' metadata, to compare with
    if line := behaviour_line(cfg.dataset, summary.get("dataset_files") or []):
        print(f"[plas] {line}", flush=True)
    return summary


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig):
    if HydraConfig.get().mode == RunMode.MULTIRUN:
        return multirun_job(cfg, task)  # Optuna reporting and the sweep's summary table
    return task(cfg)


if __name__ == "__main__":
    main()
