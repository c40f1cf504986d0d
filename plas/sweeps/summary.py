"""A sweep's summary table: one row per job (its summary.json, or the record of a job refused before it wrote
one), rebuilt under a lock after every job, and its views by configuration (`plas-sweep summary`): runs are
pooled only within one configuration (settings digest / data fingerprint), each (configuration, seed) once."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from plas.config import settings_digest
from plas.train.run_dir import SUMMARY, configuration, read_summary
from plas.utils import file_lock

TABLE_COLUMNS = ("job", "overrides", "dataset", "seed", "max_latent_action", "epsilon", "policy_steps", "status",
                 "final_normalized_score", "last_k_normalized_score", "final_return", "settings_digest",
                 "data_fingerprint", "duplicate_of", "cvae_reused", "policy_steps_done", "wall_seconds", "error")
IDENTITY = ["settings_digest", "data_fingerprint"]  # a configuration (plas.train.run_dir.configuration)
# `--best KEY`: the summary column and the setting it is, left out of the digest of the other settings
BEST_KEYS = {"max_latent_action": "policy.max_latent_action", "epsilon": "perturbation.epsilon"}

FAILED_DIR = ".failed_jobs"  # records of jobs refused before they wrote a summary.json


def job_name(run_dir: Path, sweep_dir: Path) -> str:
    try:
        return str(Path(run_dir).resolve().relative_to(Path(sweep_dir).resolve()))
    except ValueError:
        return str(run_dir)


# ---- the summary table -------------------------------------------------------------------------------
def sweep_rows(sweep_dir: Path) -> list[dict]:
    """One row per job under the directory (a sweep, or a folder of several): its summary.json (any status,
    including a killed job's `running`) and its command-line overrides, plus the jobs refused before writing
    one; `duplicate_of` names the job counted in a completed row's place (the same configuration and seed)."""
    sweep_dir = Path(sweep_dir)
    rows = []
    for path in sorted(sweep_dir.rglob(SUMMARY)):
        summary = read_summary(path.parent)
        if summary is None:
            continue
        overrides_file = path.parent / ".hydra" / "overrides.yaml"
        overrides = yaml.safe_load(overrides_file.read_text()) if overrides_file.is_file() else []
        rows.append({**summary, "job": job_name(path.parent, sweep_dir),
                     "overrides": " ".join(o for o in overrides or [] if not o.startswith("+sweep="))})
    first: dict[tuple, str] = {}
    for row in rows:
        if row.get("status") == "completed" and configuration(row):
            row["duplicate_of"] = first.setdefault((configuration(row), row.get("seed")), row["job"])
            if row["duplicate_of"] == row["job"]:
                row["duplicate_of"] = None
    for path in sorted(sweep_dir.rglob(f"{FAILED_DIR}/*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(record, dict):  # its job is named from its own sweep directory, which may lie below
            tree = job_name(path.parent.parent, sweep_dir)
            rows.append({**record, "job": record.get("job") if tree == "." else f"{tree}/{record.get('job')}"})
    return rows


def write_table(sweep_dir: Path) -> Path:
    """summary.csv and summary.md in the sweep directory, rebuilt from the jobs' files under a lock, so jobs
    ending at the same time (joblib, Slurm) each leave a complete table."""
    sweep_dir = Path(sweep_dir)
    with file_lock(sweep_dir / ".summary.lock"):
        df = pd.DataFrame(sweep_rows(sweep_dir), columns=list(TABLE_COLUMNS))
        df.to_csv(sweep_dir / "summary.csv.tmp", index=False)
        (sweep_dir / "summary.csv.tmp").replace(sweep_dir / "summary.csv")
        text = f"# {sweep_dir}\n\n" + "\n\n".join(overview(df)) + "\n\n" + _markdown(df.drop(columns=["error"])) + "\n"
        (sweep_dir / "summary.md.tmp").write_text(text)
        (sweep_dir / "summary.md.tmp").replace(sweep_dir / "summary.md")
    return sweep_dir / "summary.csv"


def overview(df) -> list[str]:
    """The table in words: jobs by status, then configurations, duplicates and runs without identity."""
    counts = df["status"].value_counts().to_dict() if len(df) else {}
    lines = [f"{len(df)} jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))]
    done = df[df["status"] == "completed"]
    known = done[has_identity(done)]
    configurations = len(known.drop_duplicates(IDENTITY))
    lines.append(f"{configurations} configurations (settings digest / data fingerprint) among {len(known)} completed "
                 f"runs; runs are pooled only within one, each (configuration, seed) counted once")
    lines += [f"duplicate: {r.job} is the same configuration ({r.settings_digest}/{r.data_fingerprint}) and seed "
              f"{r.seed} as {r.duplicate_of}: counted once, as {r.duplicate_of}"
              for r in known[known["duplicate_of"].notna()].itertuples()]
    if len(unknown := done[~has_identity(done)]):
        lines.append(f"not pooled: {len(unknown)} completed runs without a settings digest and data fingerprint in "
                     f"their summary.json (made before runs recorded them): {', '.join(unknown['job'])}")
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
    """Mean, std and number of seeds of `score` for each configuration (the `by` columns beside it); runs without
    an identity are never in it (`overview` lists them)."""
    keys = list(dict.fromkeys([*by, *IDENTITY]))
    return counted(df).groupby(keys, dropna=False)[score].agg(mean="mean", std="std", seeds="count").reset_index()


def other_settings(run_dir: Path, digest: str, key: str) -> str | None:
    """The settings digest of the run's .hydra/config.yaml without the setting `key`: runs that differ only in
    `key` share it. None where that file is missing or does not give the run's own digest."""
    try:
        cfg = OmegaConf.load(Path(run_dir) / ".hydra" / "config.yaml")
        return settings_digest(cfg, exclude=(key,)) if settings_digest(cfg) == digest else None
    except (OSError, yaml.YAMLError, OmegaConfBaseException):
        return None


def best_per_dataset(df, key: str, sweep_dir: Path, score: str = "final_normalized_score"):
    """Tables 4-5: among configurations that differ only in `key` (a BEST_KEYS column; same data), the value of
    `key` with the best mean score, chosen only among those with the most seeds; one row per dataset and
    such family, saying which configuration and why. Runs whose family is unknown are left out (`left_out`)."""
    runs = counted(df).copy()
    runs["others"] = [other_settings(Path(sweep_dir) / job, digest, BEST_KEYS[key])
                      for job, digest in zip(runs["job"], runs["settings_digest"], strict=True)]
    g = grouped(runs[runs["others"].notna()], ["dataset", "others", key], score)
    rows = []
    for _, family in g[g["seeds"] > 0].groupby(["dataset", "others", "data_fingerprint"]):
        seeds = int(family["seeds"].max())
        eligible = family[family["seeds"] == seeds]
        best = eligible.loc[eligible["mean"].idxmax()]
        fewer = len(family) - len(eligible)
        rows.append({**best.to_dict(), "chosen": f"best mean of {len(eligible)} configurations with {seeds} seeds"
                     + (f" ({fewer} with fewer seeds not considered)" if fewer else "")})
    columns = ["dataset", key, "mean", "std", "seeds", *IDENTITY, "others", "chosen"]
    return pd.DataFrame(rows, columns=columns), runs[runs["others"].isna()]
