"""A run directory's files (docs/OUTPUTS.md): the one writer the training loop uses and the one reader that
sweeps, the Hydra plugins and analysis use. Every file is written atomically with a checksum (plas.files) and
verified when read back; the directory is held by one process at a time (a lock)."""

from __future__ import annotations

import csv
import errno
import hashlib
import io
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from plas.config import settings_digest
from plas.files import (
    DamagedFile,
    json_kind,
    json_line,
    load_torch,
    parse_json_line,
    read_bytes,
    read_json,
    read_text,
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
# what a run writes itself (beside .hydra/)
OUR_FILES = (SUMMARY, EVALS, TRAIN_LOG, CHECKPOINTS, BASELINE, POLICY)
# Not among OUR_FILES: a command refused before training leaves no run directory, console.log included.
CONSOLE = "console.log"
LOCK = ".plas.lock"  # held by the process that runs in the directory (removed when it ends)
HYDRA_RECORD = ".hydra"
# The most plas reads of a run's JSON and YAML records (each a few KB) and of its eval.csv (about 100 bytes a
# row):
# a larger file is refused without being read.
RECORD_LIMIT = 4 * 2**20
EVALS_LIMIT = 64 * 2**20
# Folders never searched for run directories: a run's own sub-folders (checkpoints can be large; the trackers'
# folders hold links of their own), caches, data and tool folders hold none.
NOT_SEARCHED = frozenset({CHECKPOINTS, HYDRA_RECORD, ".git", "__pycache__", ".venv", "cvae_cache", "datasets",
                          "wandb", "tensorboard", "mlruns"})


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
            raise RunBusy(f"run directory {self.path} is in use by another plas process ({e}); wait for it "
                          "to end, or give this run another hydra.run.dir") from None

    def log(self, row: dict) -> None:
        """One row of train_log.jsonl (a phase, a step and that step's losses), with its checksum. The first
        row a phase logs in this process replaces that phase's rows from its step on: an interrupted attempt
        wrote them after the checkpoint this one resumed from (or before any checkpoint, when the phase starts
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
        """After a resume, drop the log rows written after the checkpoint (they will be written again), and
        any damaged row (a half-written last line of a killed job, a changed byte), saying how many."""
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
            print(f"[plas] {self.log_path}: discarded {len(rows) - len(good)} damaged rows (checksum "
                  "mismatch or not a log row)", flush=True)

    def save_checkpoint(self, state: dict) -> None:
        """The policy checkpoint, keeping the one it replaces (a damaged newest one falls back on it)."""
        save_torch(state, self.checkpoint_path, previous=self.previous_checkpoint_path)

    def load_checkpoint(self, device) -> tuple[dict, Path] | None:
        """The newest intact policy checkpoint as (state, path), or None. A damaged one is set aside with a
        line saying so, and the previous one is tried; an unsafe one raises plas.files.UnsafeFile."""
        found = self.intact_checkpoints(device, newest_only=True)
        return found[0] if found else None

    def intact_checkpoints(self, device, newest_only: bool = False) -> list[tuple[dict, Path]]:
        """The intact policy checkpoints as (state, path), newest first (the current one, then the one it
        replaced; a batched member resumes from whichever step every member has). A damaged one is set aside
        with a line; an unsafe one raises plas.files.UnsafeFile."""
        found, discarded = [], False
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
            found.append((state, path))
            if newest_only:
                break
        if discarded and not found:
            print("[plas] no intact policy checkpoint left: the policy phase starts from step 0", flush=True)
        return found

    def write_evals(self, rows: list[dict]) -> None:
        def write(f):
            text = ",".join(EVAL_COLUMNS) + "\n" + "".join(
                ",".join("" if r[c] is None else repr(r[c]) for c in EVAL_COLUMNS) + "\n" for r in rows)
            f.write(text.encode())
        atomic_write_bytes(self.path / EVALS, write)

    def evals_sha256(self) -> str | None:
        """The sha256 of eval.csv as it is now (recorded in a finished run's summary.json, so that an edited
        row is found; None without one)."""
        return evals_sha256(self.path / EVALS)

    def write_baseline(self, baseline: dict) -> None:
        write_json(baseline, self.path / BASELINE)

    def write_summary(self, summary: dict) -> None:
        write_json(summary, self.path / SUMMARY)

    def save_final_policy(self, state_dict: dict) -> None:
        save_torch(state_dict, self.final_policy_path)


def load_summary(run_dir: Path) -> tuple[dict | None, str | None]:
    """(the run's summary.json, None), or (None, why not) when it is missing, not a regular file of at most
    RECORD_LIMIT bytes, not a JSON object, fails its checksum, or holds a key of another type than the runner
    writes (summary_problem)."""
    path = Path(run_dir) / SUMMARY
    try:
        summary = read_json(path, RECORD_LIMIT)
    except DamagedFile as e:
        return None, e.reason
    except OSError as e:
        return None, e.strerror or str(e)
    return (None, problem) if (problem := summary_problem(summary)) else (summary, None)


def read_summary(run_dir: Path) -> dict | None:
    """The run's summary.json, or None when there is none or it cannot be used (load_summary)."""
    return load_summary(run_dir)[0]


# summary.json's keys and the JSON types the runner writes them with (docs/OUTPUTS.md). Any key may be missing
# (older runs wrote fewer) or null, but never of another type: a number given as text ("12.3"), a boolean or a
# non-finite number (NaN, Infinity) would otherwise pass for a result. `status` is required.
_OBJECTS = {
    "decoder_baseline": {"return_mean": "number", "return_std": "number", "normalized_score": "number",
                         "episodes": "whole", "returns": ["number"], "reused": "bool"},
    "data_behaviour": {"returns": ["number"], "normalized_scores": ["number"]},
    "provenance": {"git_commit": "text", "git_dirty": "bool", "command": ["text"], "python": "text",
                   "packages": {}, "device": "text", "host": "text", "started_at": "text",
                   "ended_at": "text"},
}
SUMMARY_SCHEMA = {
    **dict.fromkeys(("settings_digest", "data_fingerprint", "dataset", "env_id", "status", "cvae_key",
                     "device", "error", "eval_csv_sha256"), "text"),
    **dict.fromkeys(("seed", "last_k", "policy_steps_done", "policy_steps", "cvae_steps", "transitions"),
                    "whole"),
    **dict.fromkeys(("max_latent_action", "epsilon", "final_return", "final_normalized_score",
                     "last_k_return", "last_k_normalized_score", "wall_seconds"), "number"),
    "cvae_reused": "bool", "dataset_files": ["text"], **_OBJECTS,
}
_EXPECTED = {"text": "a string", "whole": "a whole number", "number": "a finite number",
             "bool": "true or false"}


def _type_problem(value, kind) -> str | None:
    """Why `value` is not of `kind` (a name of _EXPECTED, [kind]: an array of them, {key: kind}: an object),
    or None; null is always allowed."""
    if value is None:
        return None
    if isinstance(kind, list):
        if not isinstance(value, list):
            return f"is {json_kind(value)}, not an array"
        return next((f"item {i + 1} {p}" for i, v in enumerate(value) if (p := _type_problem(v, kind[0]))),
                    None)
    if isinstance(kind, dict):
        if not isinstance(value, dict):
            return f"is {json_kind(value)}, not an object"
        return next((f"'{k}' {p}" for k, t in kind.items()
                     if k in value and (p := _type_problem(value[k], t))), None)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    fits = {"text": isinstance(value, str), "bool": isinstance(value, bool), "whole": isinstance(value, int)
            and not isinstance(value, bool), "number": number and math.isfinite(value)}[kind]
    if fits:
        return None
    if number and not math.isfinite(value):
        return f"is a non-finite number ({value}), not {_EXPECTED[kind]}"
    shown = f" ({value[:40]!r})" if isinstance(value, str) else f" ({value})" if number else ""
    return f"is {json_kind(value)}{shown}, not {_EXPECTED[kind]}"


def summary_problem(summary: dict) -> str | None:
    """Why a summary.json object is not one the runner writes (SUMMARY_SCHEMA), in a few words; None when it
    is."""
    if not isinstance(summary.get("status"), str):
        if "status" not in summary:
            return "no 'status'"
        return f"'status' {_type_problem(summary['status'], 'text')}"
    return next((f"'{k}' {p}" for k, t in SUMMARY_SCHEMA.items() if k in summary
                 and (p := _type_problem(summary[k], t))), None)


def configuration(summary: dict) -> str | None:
    """The identity of a run's configuration: its settings digest and its data's fingerprint
    ('<settings_digest>/<data_fingerprint>'). Runs with the same one differ only in their seed; runs with
    different ones are never pooled. None for a summary without them (made before runs recorded their
    identity)."""
    digest, data = summary.get("settings_digest"), summary.get("data_fingerprint")
    if not isinstance(digest, str) or not isinstance(data, str) or not digest or not data:
        return None
    return f"{digest}/{data}"


def shared_settings_digest(run_dir: Path, summary: dict, keys: tuple[str, ...]) -> str | None:
    """The settings digest of the run's `.hydra/config.yaml` without `keys`: what the runs of a sweep over
    those keys share (e.g. Figure 6's runs differ only in policy.max_latent_action). None when there is no
    usable config (hydra_config), or when its full digest is not the summary's `settings_digest` (the config
    was edited, or another version of plas digested it): then the run cannot be matched with others beyond its
    own configuration."""
    cfg, _ = hydra_config(run_dir)
    try:
        if cfg is None or settings_digest(cfg) != summary.get("settings_digest"):
            return None
        return settings_digest(cfg, exclude=keys)
    except Exception:  # noqa: BLE001 - a config that does not resolve just means "not matched"
        return None


def read_record(path: Path) -> str:
    """The text of a run's or a sweep's JSON or YAML record (read_text, at most RECORD_LIMIT bytes):
    DamagedFile for anything but such a file (a directory, a named pipe, a device, a larger file, bytes that
    are not UTF-8), OSError where it cannot be opened."""
    return read_text(path, RECORD_LIMIT)


def _hydra_file(run_dir: Path, name: str, parse):
    """(parse(the text of .hydra/<name>), None); (None, None) where there is nothing at that path; (None, why)
    where it is not a readable file of at most RECORD_LIMIT bytes or not YAML."""
    path = Path(run_dir) / HYDRA_RECORD / name
    if not os.path.lexists(path):
        return None, None
    where = f"{HYDRA_RECORD}/{name}"
    try:
        return parse(read_record(path)), None
    except DamagedFile as e:
        return None, f"{where}: {e.reason}"
    except OSError as e:
        return None, f"{where}: {e.strerror or e}"
    except Exception:  # noqa: BLE001 - yaml and OmegaConf raise many types for text that is not their YAML
        return None, f"{where}: not valid YAML"


def hydra_config(run_dir: Path) -> tuple[DictConfig | None, str | None]:
    """The run's `.hydra/config.yaml` (Hydra's record of its settings): (config, None); (None, None) where
    there is none; (None, why) where it cannot be used (not a readable file, not YAML, not a mapping)."""
    cfg, problem = _hydra_file(run_dir, "config.yaml", lambda text: OmegaConf.load(io.StringIO(text)))
    if cfg is not None and not isinstance(cfg, DictConfig):
        return None, f"{HYDRA_RECORD}/config.yaml: a YAML list, not a mapping of settings"
    return cfg, problem


def hydra_overrides(run_dir: Path) -> tuple[list[str] | None, str | None]:
    """The run's `.hydra/overrides.yaml` (the command line's overrides) as (strings, None); (None, None) where
    there is none; (None, why) where it cannot be used (as hydra_config; or not a list of strings)."""
    overrides, problem = _hydra_file(run_dir, "overrides.yaml", lambda text: yaml.safe_load(text) or [])
    if problem:
        return None, problem
    if overrides is None:
        return None, None
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        return None, f"{HYDRA_RECORD}/overrides.yaml: not a list of overrides"
    return overrides, None


def hydra_record_dir(output_dir: str) -> str | None:
    """Hydra's `hydra.output_subdir` for a job (conf/config.yaml): `.hydra` for a new run, None (Hydra writes
    no record) for a directory that already holds a run with its record, or that another process is running
    in: re-running, resuming or a refused second process leave the record of the command that started the run
    untouched."""
    path = Path(output_dir)
    holds_run = any((path / name).exists() for name in OUR_FILES) and (path / HYDRA_RECORD).is_dir()
    return None if holds_run or is_locked(path / LOCK) else HYDRA_RECORD


def evals_sha256(path: Path) -> str | None:
    """The sha256 of the eval.csv at `path` (read as read_eval_csv reads it), None where there is none."""
    if not os.path.lexists(path):
        return None
    return hashlib.sha256(read_bytes(path, EVALS_LIMIT)).hexdigest()


def read_eval_csv(path: Path) -> list[dict]:
    """The rows of an eval.csv, as strings ('' where a value is None). Raises DamagedFile (what read_bytes
    refuses, not UTF-8 text, NUL bytes), csv.Error or OSError."""
    text = read_text(path, EVALS_LIMIT)
    if "\0" in text:  # (Python's csv module reads them as part of a value)
        raise DamagedFile(path, "NUL bytes in it: not text")
    return list(csv.DictReader(io.StringIO(text, newline="")))


def _link_problem(path: str) -> tuple[str | None, bool]:
    """(why a symbolic link found in a tree is not followed, whether it leads to a directory); (None, False)
    for a link to a file (its reader checks it)."""
    target = os.readlink(path)
    try:
        is_dir = os.path.isdir(os.path.realpath(path, strict=True))
    except OSError as e:
        return ("a loop of symbolic links" if e.errno == errno.ELOOP
                else f"a symbolic link to {target}, which does not exist"), False
    if is_dir:
        return f"a symbolic link to the directory {target}, not followed (give its target itself)", True
    return None, False


def walk_runs(root: Path, skipped: list[tuple[Path, str]]) -> Iterator[tuple[Path, set[str]]]:
    """(directory, the names in it) for root and every directory below it, minus the NOT_SEARCHED folders, in
    path order. Symbolic links below root are never followed (a loop or a link up the tree would make the walk
    endless, a link elsewhere would count runs that lie outside it): a link to a directory, to nothing, or a
    loop is added to `skipped` with why, as is a directory that cannot be listed; in a directory holding a run
    (summary.json or .hydra), links to files and links named as the run's files are left to the readers of its
    files. Iterative: any depth of nesting."""
    stack = [Path(root)]
    while stack:
        here = stack.pop()
        try:
            with os.scandir(here) as listing:
                entries = sorted(listing, key=lambda e: e.name)
        except OSError as e:
            skipped.append((here, f"cannot be listed ({e.strerror or e})"))
            continue
        names = {e.name for e in entries}
        holds_run = SUMMARY in names or HYDRA_RECORD in names
        below = []
        for e in entries:
            if e.name in NOT_SEARCHED:
                continue
            if e.is_symlink():
                why, to_dir = _link_problem(e.path)
                if why and (not holds_run or to_dir and e.name not in OUR_FILES):  # (their readers say why)
                    skipped.append((here / e.name, why))
            elif e.is_dir(follow_symlinks=False):
                below.append(here / e.name)
        yield here, names
        stack.extend(reversed(below))
