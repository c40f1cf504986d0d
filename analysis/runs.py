"""Find run directories under the given paths, read their files (docs/OUTPUTS.md), decide which runs count,
and say what number each run contributes (final evaluation or mean of the last k)."""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

from plas.data.scores import canonical_name
from plas.train.run_dir import CHECKPOINTS, EVAL_COLUMNS, EVALS, SUMMARY, read_eval_csv, read_summary

# Directories never searched: a run's own sub-folders hold no runs and checkpoints can be large.
_SKIP = {CHECKPOINTS, ".hydra", ".git", "__pycache__", ".venv", "cvae_cache", "datasets"}
# The dataset-name suffixes of data this project makes itself (plas-collect: -local; quickstart: -small).
LOCAL_SUFFIXES = ("-local", "-small")


@dataclass(frozen=True)
class Metric:
    """Which number a run contributes: its final evaluation, or the mean of its last k evaluations
    (k = None: the run's own eval.last_k, as recorded in summary.json)."""

    kind: str = "final"
    k: int | None = None

    def describe(self) -> str:
        if self.kind == "final":
            return "final evaluation of each run"
        return f"mean of the last {self.k if self.k else 'eval.last_k (per run)'} evaluations of each run"


@dataclass
class RunRecord:
    """One run directory as analysis sees it (read from its files, never the runner's own object): whether it
    counts, why not, and the number it contributes."""

    path: Path
    status: str                 # the summary's status, or missing / unreadable
    included: bool = False
    reason: str = ""            # why a run is left out
    summary: dict = field(default_factory=dict)
    evals: pd.DataFrame | None = None
    score: float | None = None  # the chosen metric: normalised score (0-100)
    ret: float | None = None    # the chosen metric: average return

    @property
    def dataset(self) -> str:
        return str(self.summary.get("dataset", "?"))

    @property
    def seed(self) -> int | None:
        return self.summary.get("seed")

    @property
    def mla(self) -> float | None:
        v = self.summary.get("max_latent_action")
        return None if v is None else float(v)

    @property
    def epsilon(self) -> float | None:
        v = self.summary.get("epsilon")
        return None if v is None else float(v)

    @property
    def setting(self) -> str:
        return "Latent" if not self.epsilon else "Latent+P"


def paper_row(dataset: str) -> str:
    """The paper's row name for a run's dataset. hopper-medium-expert-b is the paper's '(b)' and
    hopper-medium-expert its '(a)'; -local / -small data and D4RL versions map to the same row."""
    name = canonical_name(dataset)
    if name == "hopper-medium-expert":
        return "hopper-medium-expert(a)"
    if name == "hopper-medium-expert-b":
        return "hopper-medium-expert(b)"
    return name


def _is_plas_job(config: Path) -> bool:
    """A Hydra job directory of the `plas` app (its config has the policy and dataset groups), as opposed to
    another app's (plas-collect, ...) that happens to lie in the same tree."""
    if not config.is_file():
        return False
    try:
        cfg = yaml.safe_load(config.read_text())
    except (yaml.YAMLError, UnicodeDecodeError):
        return True  # unreadable: report it rather than hide it
    return isinstance(cfg, dict) and "policy" in cfg and "dataset" in cfg


def _walk(paths: list[str | Path]):
    """(directory, its file names) for every directory below the existing paths, minus the _SKIP folders."""
    for p in map(Path, paths):
        if p.exists():
            for root, dirs, files in os.walk(p):
                dirs[:] = sorted(d for d in dirs if d not in _SKIP)
                yield Path(root), files


def find_run_dirs(paths: list[str | Path]) -> tuple[list[Path], list[str]]:
    """Every directory below the paths that is a run directory (has summary.json or Hydra's .hydra/); and
    the given paths that do not exist."""
    found = [here for here, files in _walk(paths)
             if SUMMARY in files or _is_plas_job(here / ".hydra" / "config.yaml")]
    return sorted(set(found)), [str(p) for p in paths if not Path(p).exists()]


def _read_evals(path: Path) -> pd.DataFrame | None:
    """The run's eval.csv as numbers, sorted by step; None when there is none, or no usable one."""
    f = path / EVALS
    if not f.is_file():
        return None
    try:
        df = pd.DataFrame(read_eval_csv(f))
    except (OSError, UnicodeDecodeError, csv.Error):
        return None
    if "step" not in df.columns or "return_mean" not in df.columns:
        return None
    for c in EVAL_COLUMNS:
        if c in df.columns:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    return df.sort_values("step").reset_index(drop=True)


def _mean_tail(values: pd.Series, k: int) -> float | None:
    v = values.tail(k).dropna()
    return float(v.mean()) if len(v) else None


def load_run(path: Path, metric: Metric) -> RunRecord:
    """Read one run directory; never raises for a broken run, it is returned with included=False."""
    if not (path / SUMMARY).is_file():
        return RunRecord(path, "missing",
                         reason=f"no {SUMMARY} (the job never started or died before writing)")
    summary = read_summary(path)
    if summary is None:
        return RunRecord(path, "unreadable",
                         reason=f"{SUMMARY} unreadable (not UTF-8 JSON, or not a JSON object)")
    status = str(summary.get("status", "?"))
    run = RunRecord(path, status, summary=summary, evals=_read_evals(path))
    if status != "completed":
        detail = {"running": "unfinished (status 'running': still running, or killed)",
                  "diverged": "diverged", "failed": "failed", "pruned": "pruned by the sweeper"}.get(status, status)
        error = summary.get("error")
        run.reason = detail + (f": {error}" if error else "")
        return run
    run.ret, run.score = _metric_values(run, metric)
    if run.ret is None:
        run.reason = "completed without evaluations (dataset.env_id null or eval.episodes 0)"
    elif not math.isfinite(run.ret) or (run.score is not None and not math.isfinite(run.score)):
        run.reason = "non-finite evaluation"
    else:
        run.included = True
    return run


def _metric_values(run: RunRecord, metric: Metric) -> tuple[float | None, float | None]:
    s, df = run.summary, run.evals
    if df is None or df.empty:  # eval.csv gone: the summary holds the final and last-k numbers
        if metric.kind == "final":
            return s.get("final_return"), s.get("final_normalized_score")
        if metric.k is None:
            return s.get("last_k_return"), s.get("last_k_normalized_score")
        return None, None
    k = 1 if metric.kind == "final" else int(metric.k or s.get("last_k") or 1)
    score = _mean_tail(df["normalized_score"], k) if "normalized_score" in df.columns else None
    return _mean_tail(df["return_mean"], k), score


def load_runs(paths: list[str | Path], metric: Metric) -> tuple[list[RunRecord], list[str]]:
    dirs, missing = find_run_dirs(paths)
    return [load_run(d, metric) for d in dirs], missing


BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"


@dataclass
class SweepGap:
    """The jobs a grid multirun was asked for (its multirun.yaml) that have no job directory under it."""

    root: Path
    expected: int
    missing: list[list[str]]  # each missing job as its override strings, in the sweep's order
    note: str = ""            # why the grid could not be checked, when it could not


def _job_grid(multirun: dict) -> list[list[str]]:
    """Every job of a basic-sweeper multirun, as Hydra's BasicSweeper expands it: hydra.sweeper.params then the
    command line's overrides (hydra.overrides.task), the later setting of a key winning."""
    hydra = multirun.get("hydra") or {}
    params = (hydra.get("sweeper") or {}).get("params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()] + list((hydra.get("overrides") or {}).get("task") or [])
    overrides = OverridesParser.create().parse_overrides(arguments)
    return BasicSweeper.split_arguments(overrides, None)[0]


def sweep_gaps(paths: list[str | Path], run_dirs: list[Path] | None = None) -> list[SweepGap]:
    """For every grid multirun under the paths (a multirun.yaml of Hydra's basic sweeper), the jobs that have no
    job directory (.hydra/overrides.yaml) below it: not launched yet (an interrupted sweep), refused before
    training (a bad setting leaves no directory), or deleted. Other sweepers (Optuna) have no fixed grid and
    are not checked. run_dirs: the run directories already found under the paths (find_run_dirs)."""
    if run_dirs is None:
        run_dirs = find_run_dirs(paths)[0]
    launched: dict[Path, frozenset[str]] = {}
    for d in run_dirs:
        try:
            launched[Path(d)] = frozenset(map(str, yaml.safe_load((Path(d) / ".hydra" / "overrides.yaml").read_text())
                                              or []))
        except (OSError, yaml.YAMLError, UnicodeDecodeError):
            pass
    gaps = []
    for here, files in _walk(paths):
        if "multirun.yaml" not in files:
            continue
        try:
            multirun = yaml.safe_load((here / "multirun.yaml").read_text()) or {}
            if ((multirun.get("hydra") or {}).get("sweeper") or {}).get("_target_") != BASIC_SWEEPER:
                continue
            grid = _job_grid(multirun)
        except Exception as e:  # noqa: BLE001 - a sweep whose grid cannot be expanded is reported, not fatal
            gaps.append(SweepGap(here, 0, [], f"grid not checked ({type(e).__name__}: {e})".splitlines()[0]))
            continue
        below = {jobs for d, jobs in launched.items() if here in d.parents}
        gaps.append(SweepGap(here, len(grid), [job for job in grid if frozenset(job) not in below]))
    return gaps


def runs_frame(runs: list[RunRecord]) -> pd.DataFrame:
    """One row per run directory found: its settings, status, whether it counts and its numbers."""
    cols = ["path", "dataset", "paper_row", "seed", "max_latent_action", "epsilon", "setting", "status",
            "included", "reason", "return", "normalized_score"]
    return pd.DataFrame([{"path": str(r.path), "dataset": r.dataset, "paper_row": paper_row(r.dataset),
                          "seed": r.seed, "max_latent_action": r.mla, "epsilon": r.epsilon,
                          "setting": r.setting, "status": r.status, "included": r.included,
                          "reason": r.reason, "return": r.ret, "normalized_score": r.score} for r in runs],
                        columns=cols)


def report(runs: list[RunRecord], missing: list[str], metric: Metric, gaps: list[SweepGap] | None = None,
           show: int = 10) -> str:
    """The lines every command prints: what was found, which number counts, what was left out and why, and
    which jobs of a grid sweep have no directory at all."""
    used = sum(r.included for r in runs)
    lines = [f"runs: {len(runs)} run directories found, {used} used; number per run: {metric.describe()}"]
    lines += [f"  not found: {m}" for m in missing]
    for r in runs:
        if not r.included:
            lines.append(f"  left out: {r.path} [{r.dataset} seed {r.seed}] {r.reason}")
    for g in gaps or []:
        if g.note:
            lines.append(f"  sweep {g.root}: {g.note}")
        elif g.missing:
            lines.append(f"  missing: {len(g.missing)} of the {g.expected} jobs of the sweep in {g.root} have no "
                         "run directory (not launched yet, refused before training, or deleted):")
            for job in g.missing[:show]:
                lines.append("    " + " ".join(o for o in job if not o.startswith(("+sweep=", "sweep="))))
            if len(g.missing) > show:
                lines.append(f"    ... and {len(g.missing) - show} more")
    seen: dict[tuple, list[str]] = {}
    for r in runs:
        if r.included:
            seen.setdefault((r.dataset, r.mla, r.epsilon, r.seed), []).append(str(r.path))
    for (ds, mla, eps, seed), paths in seen.items():
        if len(paths) > 1:  # e.g. one sweep passed twice, or a rerun beside the original: both count
            lines.append(f"  warning: {ds} mla={mla:g} eps={eps:g} seed {seed} appears {len(paths)} times, all "
                         f"counted: {', '.join(paths)}")
    return "\n".join(lines)
