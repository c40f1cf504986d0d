"""A run directory's files (docs/OUTPUTS.md): the one writer the training loop uses and the one reader that
sweeps, the Hydra plugins and analysis use. Every file is written atomically with a checksum (plas.files) and
verified when read back; the directory is held by one process at a time (a lock)."""

from __future__ import annotations

import csv
from contextlib import contextmanager
from pathlib import Path

from omegaconf import OmegaConf

from plas.config import settings_digest
from plas.files import (
    DamagedFile,
    json_line,
    load_torch,
    parse_json_line,
    read_json,
    save_torch,
    set_aside,
    write_json,
)
from plas.utils import Busy, atomic_write_bytes, exclusive_lock, is_locked, remove_stale_tmp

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
LOCK = ".plas.lock"  # held by the process that runs in the directory (removed when it ends)
HYDRA_RECORD = ".hydra"


class RunRefused(Exception):
    """The run directory's state forbids running: one line, before anything is written."""


class RunBusy(RunRefused):
    """Another process is running in this directory."""


class RunDirectory:
    """Writes one run's files; every whole-file write is atomic (a kill never leaves half a file)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.log_path = self.path / TRAIN_LOG
        self.checkpoint_path = self.path / CHECKPOINTS / "policy.pt"
        self.previous_checkpoint_path = self.path / CHECKPOINTS / "policy.previous.pt"
        self.final_policy_path = self.path / CHECKPOINTS / "final_policy.pt"
        self.policy_path = self.path / POLICY
        self._phases_logged: set[str] = set()

    def create(self) -> None:
        """Make the directory; remove what a killed write left (temporary files of atomic writes)."""
        (self.path / CHECKPOINTS).mkdir(parents=True, exist_ok=True)
        remove_stale_tmp(self.path)
        remove_stale_tmp(self.path / CHECKPOINTS)

    @contextmanager
    def held(self):
        """This process's hold on the directory for the block; RunBusy at once if another process has it."""
        self.path.mkdir(parents=True, exist_ok=True)
        try:
            with exclusive_lock(self.path / LOCK):
                yield
        except Busy as e:
            raise RunBusy(f"run directory {self.path} is in use by another plas process ({e}); wait for it to "
                          "end, or give this run another hydra.run.dir") from None

    def log(self, row: dict) -> None:
        """One row of train_log.jsonl (a phase, a step and that step's losses), with its checksum. The first row
        a phase logs in this process replaces that phase's rows from its step on: an interrupted attempt wrote
        them after the checkpoint this one resumed from (or before any checkpoint, when the phase starts
        again)."""
        if row["phase"] not in self._phases_logged:
            self.truncate_log(row["phase"], int(row["step"]) - 1)
            self._phases_logged.add(row["phase"])
        try:
            with open(self.log_path, "a") as f:
                f.write(json_line(row))
        except OSError as e:
            raise OSError(e.errno, e.strerror, str(self.log_path)) from e

    def truncate_log(self, phase: str, step: int) -> None:
        """After a resume, drop the log rows written after the checkpoint (they will be written again), and any
        damaged row (a half-written last line of a killed job, a changed byte), saying how many."""
        if not self.log_path.is_file():
            return
        rows = [parse_json_line(line) for line in self.log_path.read_text(errors="replace").splitlines()
                if line.strip()]
        good = [r for r in rows if r is not None and isinstance(r.get("phase"), str)
                and isinstance(r.get("step"), int)]
        keep = [r for r in good if not (r["phase"] == phase and r["step"] > step)]
        if len(keep) == len(rows):
            return
        atomic_write_bytes(self.log_path, lambda f: f.write("".join(json_line(r) for r in keep).encode()))
        if len(good) < len(rows):
            print(f"[plas] {self.log_path}: discarded {len(rows) - len(good)} damaged rows (checksum mismatch or "
                  "not a log row)", flush=True)

    def save_checkpoint(self, state: dict) -> None:
        """The policy checkpoint, keeping the one it replaces (a damaged newest one falls back on it)."""
        save_torch(state, self.checkpoint_path, previous=self.previous_checkpoint_path)

    def load_checkpoint(self, device) -> tuple[dict, Path] | None:
        """The newest intact policy checkpoint as (state, path), or None. A damaged one is set aside with a line
        saying so, and the previous one is tried; an unsafe one raises plas.files.UnsafeFile."""
        discarded = False
        for path in (self.checkpoint_path, self.previous_checkpoint_path):
            if not path.is_file():
                continue
            try:
                state, _ = load_torch(path, device)
            except DamagedFile as e:
                aside = set_aside(path)
                print(f"[plas] {e}; discarded" + (f" (kept as {aside.name})" if aside else ""), flush=True)
                discarded = True
                continue
            return state, path
        if discarded:
            print("[plas] no intact policy checkpoint left: the policy phase starts from step 0", flush=True)
        return None

    def write_evals(self, rows: list[dict]) -> None:
        def write(f):
            text = ",".join(EVAL_COLUMNS) + "\n" + "".join(
                ",".join("" if r[c] is None else repr(r[c]) for c in EVAL_COLUMNS) + "\n" for r in rows)
            f.write(text.encode())
        atomic_write_bytes(self.path / EVALS, write)

    def write_baseline(self, baseline: dict) -> None:
        write_json(baseline, self.path / BASELINE)

    def write_summary(self, summary: dict) -> None:
        write_json(summary, self.path / SUMMARY)

    def save_final_policy(self, state_dict: dict) -> None:
        save_torch(state_dict, self.final_policy_path)


def load_summary(run_dir: Path) -> tuple[dict | None, str | None]:
    """(the run's summary.json, None), or (None, why not) when it is missing, unreadable, not a JSON object or
    fails its checksum."""
    path = Path(run_dir) / SUMMARY
    try:
        return read_json(path), None
    except DamagedFile as e:
        return None, e.reason
    except OSError as e:
        return None, e.strerror or str(e)


def read_summary(run_dir: Path) -> dict | None:
    """The run's summary.json, or None when there is none or it cannot be used (not UTF-8 JSON, not a JSON
    object, or its checksum does not match)."""
    return load_summary(run_dir)[0]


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


def hydra_record_dir(output_dir: str) -> str | None:
    """Hydra's `hydra.output_subdir` for a job (conf/config.yaml): `.hydra` for a new run, None (Hydra writes
    no record) for a directory that already holds a run with its record, or that another process is running
    in: re-running, resuming or a refused second process leave the record of the command that started the run
    untouched."""
    path = Path(output_dir)
    holds_run = any((path / name).exists() for name in OUR_FILES) and (path / HYDRA_RECORD).is_dir()
    return None if holds_run or is_locked(path / LOCK) else HYDRA_RECORD


def read_eval_csv(path: Path) -> list[dict]:
    """The rows of an eval.csv, as strings ('' where a value is None)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
