"""A sweep's summary table: one row per job (its summary.json, or the record of a job refused before it wrote
one), rebuilt under a lock after every job, and grouped views of it (`plas-sweep summary`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import yaml

from plas.train.run_dir import SUMMARY, read_summary
from plas.utils import file_lock

TABLE_COLUMNS = ("job", "overrides", "dataset", "seed", "max_latent_action", "epsilon", "status",
                 "final_normalized_score", "last_k_normalized_score", "final_return", "cvae_reused",
                 "policy_steps_done", "policy_steps", "wall_seconds", "error")


FAILED_DIR = ".failed_jobs"  # records of jobs refused before they wrote a summary.json


def job_name(run_dir: Path, sweep_dir: Path) -> str:
    try:
        return str(Path(run_dir).resolve().relative_to(Path(sweep_dir).resolve()))
    except ValueError:
        return str(run_dir)


# ---- the summary table -------------------------------------------------------------------------------
def sweep_rows(sweep_dir: Path) -> list[dict]:
    """One row per job of the sweep: its summary.json (any status, including a killed job's `running`) and
    its command-line overrides, plus the jobs refused before writing one."""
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
    for path in sorted((sweep_dir / FAILED_DIR).glob("*.json")):
        try:
            rows.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return rows


def write_table(sweep_dir: Path) -> Path:
    """summary.csv and summary.md in the sweep directory, rebuilt from the jobs' files under a lock, so jobs
    ending at the same time (joblib, Slurm) each leave a complete table."""
    sweep_dir = Path(sweep_dir)
    with file_lock(sweep_dir / ".summary.lock"):
        df = pd.DataFrame(sweep_rows(sweep_dir), columns=list(TABLE_COLUMNS))
        df.to_csv(sweep_dir / "summary.csv.tmp", index=False)
        (sweep_dir / "summary.csv.tmp").replace(sweep_dir / "summary.csv")
        counts = df["status"].value_counts().to_dict() if len(df) else {}
        text = (f"# {sweep_dir}\n\n{len(df)} jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
                + "\n\n" + _markdown(df.drop(columns=["error"])) + "\n")
        (sweep_dir / "summary.md.tmp").write_text(text)
        (sweep_dir / "summary.md.tmp").replace(sweep_dir / "summary.md")
    return sweep_dir / "summary.csv"


def _markdown(df) -> str:
    def cell(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def grouped(df, by: list[str], score: str = "final_normalized_score"):
    """Mean, std and count of `score` over seeds for each setting (completed jobs only)."""
    done = df[df["status"] == "completed"]
    return done.groupby(by, dropna=False)[score].agg(["mean", "std", "count"]).reset_index()


def best_per_dataset(df, key: str, score: str = "final_normalized_score"):
    """Tables 4-5: for each dataset, the value of `key` with the best mean score over seeds."""
    g = grouped(df, ["dataset", key], score)
    return g.loc[g.groupby("dataset")["mean"].idxmax()].reset_index(drop=True)
