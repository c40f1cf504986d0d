"""One job of a multirun: refuse a job directory that holds a run of other settings, hand an Optuna trial's
reporting hook to the run, record a failure that left no summary.json, and refresh the sweep's summary table
whatever happens (other jobs' rows are kept)."""

from __future__ import annotations

import contextlib
import copy
import json
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict, read_write

from plas.config import Config, SettingError, settings_digest
from plas.config_tree import trial_seeds
from plas.sweeps.search import SWEEPER_TARGET, member_reports, trial_hook
from plas.sweeps.summary import FAILED_DIR, job_name, write_table
from plas.train.batched import check_members, run_batched
from plas.train.completion import completed
from plas.train.interrupt import Interrupted
from plas.train.outcome import ending
from plas.train.prepare import typed
from plas.train.run_dir import SUMMARY, RunDirectory, read_summary


class TrialRefused(Exception):
    """A trial of K seeds refused before training (bad settings or data, a storage problem): one line, the
    launcher records the failed job and the search goes on."""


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
            if int(hc.sweeper.get("seeds_per_trial") or 1) > 1:
                result = seeds_trial(cfg, hc, run_dir)
                record.unlink(missing_ok=True)
                return result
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


# ---- an Optuna trial of K seeds ----------------------------------------------------------------------------
def seeds_trial(cfg: DictConfig, hc, trial_dir: Path) -> dict:
    """An Optuna trial of K seeds (hydra.sweeper.seeds_per_trial): the job's settings on seeds seed, ...,
    seed + K - 1 trained as the members of one batched process (plas.train.batched.run_batched: each seed's
    CVAE trained once, then reused from the cache by every later trial), member S an ordinary run directory
    trial_dir/seed=S; members already complete (a re-run trial) are not trained again. Returns the trial's
    outcome for the sweeper: its status, the members' summaries, and their shared identity."""
    seeds = trial_seeds(int(cfg.seed), int(hc.sweeper.seeds_per_trial))
    cfgs = []
    for seed in seeds:
        member = copy.deepcopy(cfg)
        with read_write(member), open_dict(member):
            member.seed = seed
        cfgs.append(member)
    dirs = [trial_dir / f"seed={seed}" for seed in seeds]
    own = [o for o in hc.overrides.task if o.split("=", 1)[0].lstrip("+~") != "seed"]
    group_dir = Path(str(hc.sweep.dir))
    try:
        settings = [typed(c) for c in cfgs]
        check_members(settings)
        done = {}
        for k, (c, d) in enumerate(zip(settings, dirs, strict=True)):
            if (summary := completed(d, c, say=True)) is not None:
                done[k] = summary
        todo = [k for k in range(len(seeds)) if k not in done]
        reports = member_reports(hc, seeds)
        with contextlib.ExitStack() as held:  # each member's directory held, as by a `plas` run (RunBusy)
            for k in todo:
                held.enter_context(RunDirectory(dirs[k]).held())
            trained = (run_batched([cfgs[k] for k in todo], [dirs[k] for k in todo],
                                   [[*own, f"seed={seeds[k]}"] for k in todo], watch=reports.watch)
                       if todo else [])
    except Interrupted as e:  # the sweeper re-queues the trial; the same command resumes the search
        e.run_dir, e.dir_key = group_dir, "hydra.sweep.dir"
        raise
    except SystemExit as e:  # check_members' one-line refusals
        raise TrialRefused(str(e.code)) from None
    except Exception as e:
        how = ending(e)
        if how.refusal is None:
            raise
        raise TrialRefused(how.refusal) from None
    members = [done[k] if k in done else trained[todo.index(k)] for k in range(len(seeds))]
    statuses = [m["status"] for m in members]
    for d, m in zip(dirs, members, strict=True):
        print(f"[plas] seed {m['seed']}: {m['status']}; results in {d}", flush=True)
    status, error = "completed", None
    if "pruned" in statuses:
        status, error = "pruned", next(m["error"] for m in members if m["status"] == "pruned")
    elif "interrupted" in statuses:
        status, error = "interrupted", next(m["error"] for m in members if m["status"] == "interrupted")
    elif any(s != "completed" for s in statuses):
        bad = [m for m in members if m["status"] != "completed"]
        status = "failed"
        error = "; ".join(f"member seed={m['seed']} {m['status']}: {m.get('error')}" for m in bad)
    first = members[0]
    return {"status": status, "error": error, "seeds": seeds, "members": members,
            "settings_digest": first.get("settings_digest"),
            "data_fingerprint": first.get("data_fingerprint")}
