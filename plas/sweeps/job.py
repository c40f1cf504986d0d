"""One job of a multirun: hand an Optuna trial's reporting hook to the run, record a failure that left no
summary.json, and refresh the sweep's summary table whatever happens (other jobs' rows are kept)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig

from plas.sweeps.search import SWEEPER_TARGET, trial_hook
from plas.sweeps.summary import FAILED_DIR, job_name, write_table
from plas.train.run_dir import SUMMARY


# ---- one job of a multirun ---------------------------------------------------------------------------
def multirun_job(cfg, task):
    """Run one multirun job (`task(cfg, on_eval)`): hand an Optuna trial's reporting hook to the run, record a failure that left
    no summary.json, and refresh the sweep's summary table whatever happens (other jobs' rows are kept)."""
    hc = HydraConfig.get()
    run_dir, sweep_dir = Path(hc.runtime.output_dir), Path(str(hc.sweep.dir))
    record = sweep_dir / FAILED_DIR / (job_name(run_dir, sweep_dir).replace("/", "__") + ".json")
    try:
        hook = None
        if str(hc.sweeper.get("_target_", "")) == SWEEPER_TARGET:
            hook = trial_hook(hc)
        result = task(cfg, on_eval=hook)
        record.unlink(missing_ok=True)
        return result
    except BaseException as e:
        if not (run_dir / SUMMARY).is_file():
            record.parent.mkdir(parents=True, exist_ok=True)
            record.write_text(json.dumps({"job": job_name(run_dir, sweep_dir), "status": "failed",
                                          "overrides": " ".join(hc.overrides.task),
                                          "error": f"{type(e).__name__}: {e}"}))
        raise
    finally:
        try:
            write_table(sweep_dir)
        except Exception as e:  # the table is a convenience; it must never turn a finished job into a failure
            print(f"[plas] could not update {sweep_dir / 'summary.csv'}: {e}", file=sys.stderr)
