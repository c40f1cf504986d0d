"""A run directory's files (docs/OUTPUTS.md): the one writer the training loop uses and the one reader that
sweeps, the Hydra plugins and analysis use."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from omegaconf import OmegaConf

from plas.config import settings_digest
from plas.utils import atomic_write_bytes, atomic_write_json

EVAL_COLUMNS = ("step", "return_mean", "return_std", "normalized_score", "episodes", "wall_seconds")
SUMMARY = "summary.json"
EVALS = "eval.csv"
TRAIN_LOG = "train_log.jsonl"
CHECKPOINTS = "checkpoints"
BASELINE = "decoder_baseline.json"
POLICY = "policy.pt"  # the self-contained policy file (plas.policy)
OUR_FILES = (SUMMARY, EVALS, TRAIN_LOG, CHECKPOINTS, BASELINE, POLICY)  # what a run writes itself (beside .hydra/)
# Not among OUR_FILES: a command refused before training leaves no run directory, console.log included.
CONSOLE = "console.log"


class RunDirectory:
    """Writes one run's files; every whole-file write is atomic (a kill never leaves half a file)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.log_path = self.path / TRAIN_LOG
        self.checkpoint_path = self.path / CHECKPOINTS / "policy.pt"
        self.final_policy_path = self.path / CHECKPOINTS / "final_policy.pt"
        self.policy_path = self.path / POLICY

    def create(self) -> None:
        (self.path / CHECKPOINTS).mkdir(parents=True, exist_ok=True)

    def log(self, row: dict) -> None:
        """One row of train_log.jsonl (a phase, a step and that step's losses)."""
        with open(self.log_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def truncate_log(self, phase: str, step: int) -> None:
        """After a resume, drop the log rows written after the checkpoint (they will be written again)."""
        if not self.log_path.is_file():
            return
        rows = [json.loads(line) for line in self.log_path.read_text().splitlines() if line.strip()]
        keep = [r for r in rows if not (r["phase"] == phase and r["step"] > step)]
        atomic_write_bytes(self.log_path, lambda f: f.write("".join(json.dumps(r) + "\n" for r in keep).encode()))

    def write_evals(self, rows: list[dict]) -> None:
        def write(f):
            text = ",".join(EVAL_COLUMNS) + "\n" + "".join(
                ",".join("" if r[c] is None else repr(r[c]) for c in EVAL_COLUMNS) + "\n" for r in rows)
            f.write(text.encode())
        atomic_write_bytes(self.path / EVALS, write)

    def write_baseline(self, baseline: dict) -> None:
        atomic_write_json(baseline, self.path / BASELINE)

    def write_summary(self, summary: dict) -> None:
        atomic_write_json(summary, self.path / SUMMARY)


def read_summary(run_dir: Path) -> dict | None:
    """The run's summary.json, or None when there is none or it cannot be read (not UTF-8 JSON, or not a
    JSON object)."""
    path = Path(run_dir) / SUMMARY
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):  # ValueError: json.JSONDecodeError and UnicodeDecodeError
        return None
    return summary if isinstance(summary, dict) else None


def configuration(summary: dict) -> str | None:
    """The identity of a run's configuration: its settings digest and its data's fingerprint
    ('<settings_digest>/<data_fingerprint>'). Runs with the same one differ only in their seed; runs with
    different ones are never pooled. None for a summary without them (made before runs recorded their identity)."""
    digest, data = summary.get("settings_digest"), summary.get("data_fingerprint")
    if not isinstance(digest, str) or not isinstance(data, str) or not digest or not data:
        return None
    return f"{digest}/{data}"


def shared_settings_digest(run_dir: Path, summary: dict, keys: tuple[str, ...]) -> str | None:
    """The settings digest of the run's `.hydra/config.yaml` without `keys`: what the runs of a sweep over those
    keys share (e.g. Figure 6's runs differ only in policy.max_latent_action). None when there is no readable
    config, or when its full digest is not the summary's `settings_digest` (the config was edited, or another
    version of plas digested it): then the run cannot be matched with others beyond its own configuration."""
    try:
        cfg = OmegaConf.load(Path(run_dir) / ".hydra" / "config.yaml")
        if settings_digest(cfg) != summary.get("settings_digest"):
            return None
        return settings_digest(cfg, exclude=keys)
    except Exception:  # noqa: BLE001 - any unreadable or unresolvable config just means "not matched"
        return None


def already_completed(run_dir: Path) -> dict | None:
    """The summary of a run directory whose run completed (it is then skipped), else None."""
    summary = read_summary(run_dir) if (Path(run_dir) / SUMMARY).is_file() else None
    return summary if summary is not None and summary.get("status") == "completed" else None


def read_eval_csv(path: Path) -> list[dict]:
    """The rows of an eval.csv, as strings ('' where a value is None)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
