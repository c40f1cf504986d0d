"""One job of a multirun: refuse a job directory that holds a run of other settings, hand an Optuna trial's
reporting hook to the run, record a failure that left no summary.json, and refresh the sweep's summary table
whatever happens (other jobs' rows are kept)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig

from plas.config import Config, SettingError, settings_digest
from plas.sweeps.search import SWEEPER_TARGET, trial_hook
from plas.sweeps.summary import FAILED_DIR, job_name, write_table
from plas.train.outcome import ending
from plas.train.prepare import typed
from plas.train.run_dir import SUMMARY, read_summary


class OtherSettings(Exception):
    """The job's directory holds a run of other settings: it is neither skipped as done nor resumed."""


def check_same_settings(cfg: Config, run_dir: Path) -> None:
    """A job directory already holding a run (completed, or interrupted with its checkpoint) of another
    settings digest would otherwise be skipped as done, or resumed, with that run's results: refuse it. (A
    sweep's own tree carries its settings digest; this catches an explicit hydra.sweep.dir shared by two
    settings.)"""
    theirs = (read_summary(run_dir) or {}).get("settings_digest")
    if theirs and theirs != (mine := settings_digest(cfg)):
        raise OtherSettings(f"{run_dir} holds a run of other settings (settings digest {theirs}; this job's "
                            f"is {mine}): it is neither skipped nor resumed; give this sweep its own "
                            "hydra.sweep.dir")


# ---- one job of a multirun ---------------------------------------------------------------------------
def multirun_job(cfg, task):
    """Run one multirun job (`task(settings, on_eval)`, the job's config as the schema's typed object): hand
    an Optuna trial's reporting hook to the run, record a failure that left no summary.json, and refresh the
    sweep's summary table whatever happens (other jobs' rows are kept)."""
    hc = HydraConfig.get()
    run_dir, sweep_dir = Path(hc.runtime.output_dir), Path(str(hc.sweep.dir))
    record = sweep_dir / FAILED_DIR / (job_name(run_dir, sweep_dir).replace("/", "__") + ".json")
    try:
        try:
            settings = typed(cfg)
        except SettingError:  # the task refuses it, in one line
            settings = cfg
        check_same_settings(settings, run_dir)
        hook = None
        if str(hc.sweeper.get("_target_", "")) == SWEEPER_TARGET:
            hook = trial_hook(hc)
        result = task(settings, on_eval=hook)
        record.unlink(missing_ok=True)
        return result
    except BaseException as e:
        if not (run_dir / SUMMARY).is_file():
            record.parent.mkdir(parents=True, exist_ok=True)
            status = ending(e).status  # interrupted (Ctrl-C, SIGTERM) or failed
            record.write_text(json.dumps({"job": job_name(run_dir, sweep_dir), "status": status,
                                          "overrides": " ".join(hc.overrides.task),
                                          "error": f"{type(e).__name__}: {e}"}))
        raise
    finally:
        try:
            write_table(sweep_dir)
        except Exception as e:  # the table is a convenience; it must never turn a finished job into a failure
            print(f"[plas] could not update {sweep_dir / 'summary.csv'}: {e}", file=sys.stderr)
