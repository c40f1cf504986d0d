"""A sweep's summary table: one row per job (its summary.json, or the record of a job refused before it wrote
one), rebuilt under a lock after every job, and its views by configuration (`plas-sweep summary`): runs are
pooled only within one configuration (settings digest / data fingerprint), each (configuration, seed) once."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pandas as pd

from plas.files import DamagedFile, read_json
from plas.train.run_dir import (
    RECORD_LIMIT,
    SUMMARY,
    configuration,
    hydra_overrides,
    load_summary,
    shared_settings_digest,
    walk_runs,
)
from plas.utils import atomic_write_bytes, file_lock

TABLE_COLUMNS = ("job", "overrides", "dataset", "seed", "max_latent_action", "epsilon", "policy_steps",
                 "status", "final_normalized_score", "last_k_normalized_score", "final_return",
                 "settings_digest", "data_fingerprint", "duplicate_of", "cvae_reused", "policy_steps_done",
                 "wall_seconds", "error")
IDENTITY = ["settings_digest", "data_fingerprint"]  # a configuration (plas.train.run_dir.configuration)
# `--best KEY`: the summary column and the setting it is, left out of the digest of the other settings
BEST_KEYS = {"max_latent_action": "policy.max_latent_action", "epsilon": "perturbation.epsilon"}

FAILED_DIR = ".failed_jobs"  # records of jobs refused before they wrote a summary.json
# The status of a row for what could not be read: a job whose summary.json (or failure record) cannot be used,
# and a link or folder the search did not enter (plas.train.run_dir.walk_runs). Listed on `left out:` lines.
UNREADABLE, NOT_SEARCHED = "unreadable", "not searched"


def job_name(run_dir: Path, sweep_dir: Path) -> str:
    """The directory relative to the sweep's. Only its parent is resolved: it may be a link the search did not
    follow (a loop of links has no resolved path at all)."""
    run_dir, top = Path(run_dir), Path(os.path.realpath(sweep_dir))
    if Path(os.path.realpath(run_dir)) == top:
        return "."
    try:
        return str((Path(os.path.realpath(run_dir.parent)) / run_dir.name).relative_to(top))
    except ValueError:
        return str(run_dir)


# ---- the summary table -------------------------------------------------------------------------------
def sweep_rows(sweep_dir: Path) -> list[dict]:
    """One row per job under the directory (a sweep, or a folder of several): its summary.json (any status,
    including a killed job's `running`) and its command-line overrides, plus the jobs refused before writing
    one; `duplicate_of` names the job counted in a completed row's place (the same configuration and seed). A
    summary.json or failure record that cannot be used is a row of status `unreadable`, and a link or folder
    the search did not enter one of status `not searched`, their `error` saying why: listed, never counted."""
    sweep_dir = Path(sweep_dir)
    rows, records, skipped = [], [], []
    for here, names in walk_runs(sweep_dir, skipped):
        if here.name == FAILED_DIR:
            records += [here / n for n in sorted(names) if n.endswith(".json")]
        if SUMMARY not in names:
            continue
        summary, problem = load_summary(here)
        if summary is None:
            rows.append({"job": job_name(here, sweep_dir), "status": UNREADABLE,
                         "error": f"{SUMMARY}: {problem}"})
            continue
        overrides, problem = hydra_overrides(here)
        rows.append({**summary, "job": job_name(here, sweep_dir),
                     "overrides": f"({problem})" if problem else
                     " ".join(o for o in overrides or [] if not o.startswith("+sweep="))})
    first: dict[tuple, str] = {}
    for row in rows:
        if row.get("status") == "completed" and configuration(row):
            row["duplicate_of"] = first.setdefault((configuration(row), row.get("seed")), row["job"])
            if row["duplicate_of"] == row["job"]:
                row["duplicate_of"] = None
    for path in records:
        rows.append(_failure_row(path, job_name(path.parent.parent, sweep_dir)))
    rows += [{"job": job_name(path, sweep_dir), "status": NOT_SEARCHED, "error": why}
             for path, why in skipped]
    return rows


def _failure_row(path: Path, tree: str) -> dict:
    """The row of a job refused before it wrote a summary.json (plas.sweeps.job writes the record); its job is
    named from its own sweep directory (`tree`), which may lie below the one summarised."""
    where = f"{tree}/{FAILED_DIR}/{path.name}" if tree != "." else f"{FAILED_DIR}/{path.name}"
    try:
        record = read_json(path, RECORD_LIMIT)
    except (DamagedFile, OSError) as e:
        return {"job": where, "status": UNREADABLE, "error": getattr(e, "reason", None) or e.strerror}
    if not all(isinstance(record.get(k), str) for k in ("job", "status")) or \
            not all(isinstance(record.get(k), (str, type(None))) for k in ("overrides", "error")):
        return {"job": where, "status": UNREADABLE,
                "error": "not a record of a failed job (job, status, overrides, error)"}
    return {k: record.get(k) for k in ("status", "overrides", "error")} | \
        {"job": record["job"] if tree == "." else f"{tree}/{record['job']}"}


def write_table(sweep_dir: Path) -> Path:
    """summary.csv and summary.md in the sweep directory, rebuilt from the jobs' files under a lock, so jobs
    ending at the same time (joblib, Slurm) each leave a complete table."""
    sweep_dir = Path(sweep_dir)
    with file_lock(sweep_dir / ".summary.lock"):
        df = pd.DataFrame(sweep_rows(sweep_dir), columns=list(TABLE_COLUMNS))
        # (atomic: a failed write, say a folder where summary.csv goes or a full disk, leaves no
        # temporary file)
        atomic_write_bytes(sweep_dir / "summary.csv", lambda f: f.write(df.to_csv(index=False).encode()))
        text = (f"# {sweep_dir}\n\n" + "\n\n".join(overview(df)) + "\n\n"
                + _markdown(df.drop(columns=["error"])) + "\n")
        atomic_write_bytes(sweep_dir / "summary.md", lambda f: f.write(text.encode()))
    return sweep_dir / "summary.csv"


def overview(df) -> list[str]:
    """The table in words: jobs by status, then configurations, duplicates and runs without identity."""
    counts = df["status"].value_counts().to_dict() if len(df) else {}
    lines = [f"{len(df)} jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))]
    done = df[df["status"] == "completed"]
    known = done[has_identity(done)]
    configurations = len(known.drop_duplicates(IDENTITY))
    lines.append(f"{configurations} configurations (settings digest / data fingerprint) among {len(known)} "
                 "completed runs; runs are pooled only within one, each (configuration, seed) counted once")
    lines += [f"duplicate: {r.job} is the same configuration ({r.settings_digest}/{r.data_fingerprint}) and "
              f"seed {r.seed} as {r.duplicate_of}: counted once, as {r.duplicate_of}"
              for r in known[known["duplicate_of"].notna()].itertuples()]
    if len(unknown := done[~has_identity(done)]):
        lines.append(f"not pooled: {len(unknown)} completed runs without a settings digest and data "
                     "fingerprint in their summary.json (made before runs recorded them): "
                     f"{', '.join(unknown['job'])}")
    lines += [f"left out: {r.job}: {r.error}"
              for r in df[df["status"].isin([UNREADABLE, NOT_SEARCHED])].itertuples()]
    return lines


def _markdown(df) -> str:
    def cell(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


# ---- views by configuration --------------------------------------------------------------------------
def has_identity(df) -> pd.Series:
    return df["settings_digest"].notna() & df["data_fingerprint"].notna() & (df["settings_digest"] != "") & (
        df["data_fingerprint"] != "")


def counted(df):
    """The runs that count: completed, with an identity, each (configuration, seed) once."""
    done = df[df["status"] == "completed"]
    return done[has_identity(done) & done["duplicate_of"].isna()]


def grouped(df, by: list[str], score: str = "final_normalized_score"):
    """Mean, std and number of seeds of `score` for each configuration (the `by` columns beside it); runs
    without an identity are never in it (`overview` lists them)."""
    keys = list(dict.fromkeys([*by, *IDENTITY]))
    return (counted(df).groupby(keys, dropna=False)[score].agg(mean="mean", std="std", seeds="count")
            .reset_index())


def best_per_dataset(df, key: str, sweep_dir: Path, score: str = "final_normalized_score"):
    """Tables 4-5: among configurations that differ only in `key` (a BEST_KEYS column; same data), the value
    of `key` with the best mean score, chosen only among those with the most seeds; one row per dataset and
    such family, saying which configuration and why. Runs whose family is unknown are left out
    (`left_out`)."""
    runs = counted(df).copy()
    runs["others"] = [shared_settings_digest(Path(sweep_dir) / job, {"settings_digest": digest},
                                             (BEST_KEYS[key],))
                      for job, digest in zip(runs["job"], runs["settings_digest"], strict=True)]
    g = grouped(runs[runs["others"].notna()], ["dataset", "others", key], score)
    rows = []
    for _, family in g[g["seeds"] > 0].groupby(["dataset", "others", "data_fingerprint"]):
        seeds = int(family["seeds"].max())
        eligible = family[family["seeds"] == seeds]
        best = eligible.loc[eligible["mean"].idxmax()]
        fewer = len(family) - len(eligible)
        rows.append({**best.to_dict(),
                     "chosen": f"best mean of {len(eligible)} configurations with {seeds} seeds"
                     + (f" ({fewer} with fewer seeds not considered)" if fewer else "")})
    columns = ["dataset", key, "mean", "std", "seeds", *IDENTITY, "others", "chosen"]
    return pd.DataFrame(rows, columns=columns), runs[runs["others"].isna()]
