"""The `plas` app's job: one PLAS run (or a multirun's job) in the directory Hydra made for it, its end
decided once (plas.train.outcome): a result, one line for bad input or a storage problem, or a crash.

Imported by plas.cli.train's app once the settings are checked, so that the command's refusals answer without
torch."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from plas.cli import DIVERGED_EXIT, fail
from plas.cli.composing import remove_made_folders
from plas.common import is_locked
from plas.config import Config
from plas.data.sources import behaviour_line
from plas.sweeps.job import multirun_job
from plas.sweeps.submitit_job import submitit_signals
from plas.train.console import console_log
from plas.train.interrupt import Interrupted
from plas.train.outcome import ending
from plas.train.prepare import dataset_node, typed
from plas.train.run_dir import CONSOLE, LOCK, OUR_FILES
from plas.train.runner import run


def job(cfg: DictConfig) -> dict:
    """The app's job: a single run, or one job of a multirun (Optuna reporting and the sweep's summary
    table)."""
    if HydraConfig.get().mode == RunMode.MULTIRUN:
        with submitit_signals():  # a submitit (Slurm) job: plas, not submitit, answers SIGTERM and SIGUSR2
            return multirun_job(cfg, task)
    return task(cfg)


class UserError(Exception):
    """Bad settings or data: reported as one line, before any training."""


def _discard_if_fresh(run_dir: Path) -> None:
    """Hydra creates the run directory before the job starts; if the job is refused before writing anything
    of its own, remove what Hydra put there so a bad command leaves nothing behind."""
    if run_dir.is_dir() and not any((run_dir / name).exists() for name in OUR_FILES):
        shutil.rmtree(run_dir, ignore_errors=True)
        remove_made_folders(run_dir)


def task(cfg: DictConfig, on_eval=None) -> dict:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    # in the job's own process, whichever launcher started it; not into a directory another process runs in
    # (the run then refuses, RunBusy)
    with console_log([] if is_locked(run_dir / LOCK) else [run_dir / CONSOLE]):
        return _task(cfg, run_dir, on_eval)


def _task(cfg: DictConfig, run_dir: Path, on_eval) -> dict:
    hc = HydraConfig.get()
    group_dir = Path(str(hc.sweep.dir)) if hc.mode == RunMode.MULTIRUN else None  # a sweep: one tracker group
    try:
        settings = typed(cfg)  # the composed config as the schema's typed object, once (SettingError)
        summary = run(settings, run_dir, on_eval=on_eval, group_dir=group_dir)
    except Interrupted as e:  # `main` says how to resume: the same command, in the same run / sweep directory
        e.run_dir = group_dir or run_dir
        e.dir_key = "hydra.run.dir" if group_dir is None else "hydra.sweep.dir"
        raise
    except Exception as e:
        how = ending(e)  # bad input or a storage problem: one line; anything else: a crash
        if how.refusal is None:
            raise
        if not how.busy:  # (a busy directory is another process's: leave it as it is)
            _discard_if_fresh(run_dir)
        if hc.mode == RunMode.MULTIRUN:
            raise UserError(how.refusal) from None  # the launcher records the failed job; the sweep goes on
        fail("plas", how.refusal)
    print(f"[plas] {summary['status']}: dataset {summary['dataset']}; results in {run_dir}", flush=True)
    for line in end_lines(summary, settings):
        print(f"[plas]   {line}", flush=True)
    if summary["status"] == "diverged" and hc.mode != RunMode.MULTIRUN:  # a sweep records it and goes on
        print(f"plas: {summary.get('error')}", file=sys.stderr)
        sys.exit(DIVERGED_EXIT)
    return summary


def end_lines(summary: dict, cfg: Config) -> list[str]:
    """The policy, the decoder baseline and the data's behaviour side by side: return (normalised score)."""
    def cell(ret, score) -> str:
        return "-" if ret is None else f"{ret:.1f}" + ("" if score is None else f" ({score:.1f})")

    k = summary.get("last_k")
    final = cell(summary.get("final_return"), summary.get("final_normalized_score"))
    lines = [f"policy, final evaluation:     {final}"]
    if summary.get("last_k_return") is not None and k and k > 1:
        lines.append(f"policy, mean of last {k:<2} evals: "
                     f"{cell(summary['last_k_return'], summary.get('last_k_normalized_score'))}")
    base = summary.get("decoder_baseline")
    if base:
        lines.append(f"decoder baseline (z = 0):     {cell(base['return_mean'], base['normalized_score'])}")
    # the data's own level, from the files' metadata, to compare with
    if line := behaviour_line(dataset_node(cfg), summary.get("dataset_files") or []):
        lines.append(line)
    return lines


