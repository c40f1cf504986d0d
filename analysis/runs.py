"""Find run directories under the given paths, read their files (docs/OUTPUTS.md), decide which runs count and
which configuration each belongs to (its settings digest and data fingerprint; the same configuration and seed
twice counts once), and say what number each run contributes (final evaluation or mean of the last k)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

from analysis.evals import BadEvals, checked_evals, number
from plas.data.scores import canonical_name
from plas.train.run_dir import (
    SUMMARY,
    configuration,
    hydra_config,
    hydra_overrides,
    load_summary,
    read_record,
    shared_settings_digest,
    walk_runs,
)

# The dataset-name suffixes of data this project makes itself (plas-collect: -local; quickstart: -small).
LOCAL_SUFFIXES = ("-local", "-small")
NOT_SEARCHED = "not searched"  # the status of a link or folder the search did not enter (walk_runs)
# The settings Figures 6 and 7 sweep: runs equal in everything else form one line of those figures (a family).
SWEPT = ("policy.max_latent_action", "perturbation.epsilon")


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
    counts, why not, its configuration and the number it contributes."""

    path: Path
    status: str                 # the summary's status, or missing / unreadable
    included: bool = False
    reason: str = ""            # why a run is left out
    summary: dict = field(default_factory=dict)
    evals: pd.DataFrame | None = None
    score: float | None = None  # the chosen metric: normalised score (0-100)
    ret: float | None = None    # the chosen metric: average return
    family: str | None = None   # settings digest without SWEPT (shared_settings_digest) / data fingerprint
    duplicate_of: Path | None = None
    warning: str = ""           # what is wrong with a counted run's other files (its .hydra/config.yaml)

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

    @property
    def configuration(self) -> str | None:
        """'<settings digest>/<data fingerprint>': runs with the same one differ only in their seed."""
        return configuration(self.summary)

    @property
    def config_id(self) -> str:
        """The configuration as tables and figures name it: the first 8 characters of each part."""
        return short_id(self.configuration)

    @property
    def family_key(self) -> str:
        """The line of Figures 6 and 7 the run belongs to: its family, or its own configuration when
        unknown."""
        return self.family or f"own:{self.configuration}"

    @property
    def policy_steps(self) -> int | None:
        return self.summary.get("policy_steps")

    @property
    def baseline(self) -> tuple[float | None, float | None]:
        """The decoder baseline (z = 0) of the run: (return, normalised score); (None, None) when not
        recorded."""
        b = self.summary.get("decoder_baseline")
        try:
            return (number(b.get("return_mean")), number(b.get("normalized_score"))) if isinstance(b, dict) \
                else (None, None)
        except BadEvals:
            return None, None

    @property
    def behaviour(self) -> tuple[float | None, float | None]:
        """The data's behaviour return and normalised score, when its one file records it; a dataset of
        several source files has no single behaviour return: (None, None)."""
        b = self.summary.get("data_behaviour")
        if not isinstance(b, dict) or not isinstance(b.get("returns"), list) or len(b["returns"]) != 1:
            return None, None
        scores = b.get("normalized_scores")
        try:
            return number(b["returns"][0]), number(scores[0]) if isinstance(scores, list) and scores else None
        except BadEvals:
            return None, None

    @property
    def git_commit(self) -> str | None:
        p = self.summary.get("provenance")
        return p.get("git_commit") if isinstance(p, dict) else None


def short_id(configuration: str | None) -> str:
    if not configuration:
        return "?"
    digest, _, data = configuration.partition("/")
    return f"{digest[:8]}/{data[:8]}"


def shown(path) -> str:
    """A run's path as the CSVs give it: relative to the current directory when it lies below it (so that the
    files made from a checkout's runs are the same in every clone of it), else absolute."""
    if not path:
        return ""
    path = Path(path)
    try:
        # realpath, not resolve(): it never raises, also for a loop of links (a run left out as one)
        return os.path.relpath(path) if Path(os.path.realpath(path)).is_relative_to(Path.cwd().resolve()) \
            else str(path)
    except ValueError:
        return str(path)


def paper_row(dataset: str) -> str:
    """The paper's row name for a run's dataset. hopper-medium-expert-b is the paper's '(b)' and
    hopper-medium-expert its '(a)'; -local / -small data and D4RL versions map to the same row."""
    name = canonical_name(dataset)
    if name == "hopper-medium-expert":
        return "hopper-medium-expert(a)"
    if name == "hopper-medium-expert-b":
        return "hopper-medium-expert(b)"
    return name


def _is_plas_job(run_dir: Path) -> bool:
    """A Hydra job directory of the `plas` app (its config has the policy and dataset groups), as opposed to
    another app's (plas-collect, ...) that happens to lie in the same tree; one whose config cannot be read is
    reported rather than hidden."""
    cfg, problem = hydra_config(run_dir)
    return problem is not None or (cfg is not None and "policy" in cfg and "dataset" in cfg)


def _walk(paths: list[str | Path], skipped: list[tuple[Path, str]]):
    """(directory, the names in it) below every existing path (plas.train.run_dir.walk_runs: links are not
    followed); a given path that is not a directory is added to `skipped`."""
    for p in map(Path, paths):
        if p.is_dir():
            yield from walk_runs(p, skipped)
        elif os.path.lexists(p):
            skipped.append((p, "not a directory (give run or multirun directories)"))


def find_run_dirs(paths: list[str | Path], skipped: list[tuple[Path, str]] | None = None
                  ) -> tuple[list[Path], list[str]]:
    """Every directory below the paths that is a run directory (has summary.json, whatever it is, or Hydra's
    .hydra/config.yaml of a plas job); and the given paths that do not exist. Links and folders the search did
    not enter go to `skipped`, with why."""
    skipped = [] if skipped is None else skipped
    found = [here for here, names in _walk(paths, skipped) if SUMMARY in names or _is_plas_job(here)]
    return sorted({p.resolve() for p in found}), [str(p) for p in paths if not os.path.lexists(p)]


_STATUS = {"running": "unfinished (status 'running': still running, or killed)", "diverged": "diverged",
           "failed": "failed", "pruned": "pruned by the sweeper"}


def load_run(path: Path, metric: Metric) -> RunRecord:
    """Read one run directory; never raises for a broken run, it is returned with included=False and the
    reason. A completed run counts when it has its identity (configuration and seed), an eval.csv that agrees
    with its summary (or none), and finite numbers."""
    if not os.path.lexists(path / SUMMARY):
        problem = hydra_config(path)[1]
        return RunRecord(path, "missing",
                         reason=f"no {SUMMARY} (the job never started or died before writing)"
                         + (f"; {problem}" if problem else ""))
    summary, problem = load_summary(path)
    if summary is None:
        return RunRecord(path, "unreadable", reason=f"{SUMMARY} unreadable: {problem}")
    status = str(summary.get("status", "?"))
    run = RunRecord(path, status, summary=summary)
    if status != "completed":
        error = summary.get("error")
        run.reason = _STATUS.get(status, status) + (f": {error}" if error else "")
        return run
    if run.configuration is None:
        run.reason = (f"no settings_digest / data_fingerprint in {SUMMARY} (written before runs recorded "
                      "their identity): its configuration is unknown, so it is never pooled with other runs")
        return run
    if not isinstance(run.seed, int) or isinstance(run.seed, bool):
        run.reason = f"no integer seed in {SUMMARY} ({run.seed!r})"
        return run
    numbers = ("final_return", "final_normalized_score") if metric.kind == "final" else \
        ("last_k_return", "last_k_normalized_score") if metric.k in (None, summary.get("last_k")) else ()
    if absent := [k for k in numbers if k not in summary]:  # null says "no such number"; no key says nothing
        run.reason = f"no '{absent[0]}' in {SUMMARY}"
        return run
    try:
        run.evals = checked_evals(path, summary)
        run.ret, run.score = _metric_values(run, metric)
    except BadEvals as e:
        run.evals, run.reason = None, str(e)
        return run
    if run.ret is None:
        run.reason = run.reason or "completed without evaluations (dataset.env_id null or eval.episodes 0)"
        return run
    run.family = shared_settings_digest(path, summary, SWEPT)
    if run.family is not None:
        run.family += "/" + summary["data_fingerprint"]
    elif problem := hydra_config(path)[1]:
        run.warning = f"{problem}: counted from its {SUMMARY}, but a line of its own in Figures 6 and 7"
    run.included = True
    return run


def _metric_values(run: RunRecord, metric: Metric) -> tuple[float | None, float | None]:
    """The summary's own numbers (final or last-k with the run's k); only another k is computed from eval.csv
    (which has been checked against the summary)."""
    s, df = run.summary, run.evals
    try:
        if metric.kind == "final":
            return number(s.get("final_return")), number(s.get("final_normalized_score"))
        if metric.k is None or metric.k == s.get("last_k"):
            return number(s.get("last_k_return")), number(s.get("last_k_normalized_score"))
    except BadEvals as e:
        raise BadEvals(f"{SUMMARY}: {e}") from None
    if df is None:
        run.reason = (f"--k {metric.k} needs the run's eval.csv (gone; {SUMMARY} holds only its last "
                      f"{s.get('last_k')})")
        return None, None
    tail = df.tail(metric.k)
    if tail.empty:
        return None, None
    scores = tail["normalized_score"].dropna()
    return float(tail["return_mean"].mean()), float(scores.mean()) if len(scores) else None


def mark_duplicates(runs: list[RunRecord]) -> None:
    """The same (configuration, seed) found in several directories (a sweep passed twice, a copy, a rerun
    beside the original) counts once: the first in path order; the others are left out as duplicates of it."""
    first: dict[tuple[str, int], RunRecord] = {}
    for r in sorted(runs, key=lambda r: str(r.path)):
        if not r.included:
            continue
        kept = first.setdefault((r.configuration, r.seed), r)
        if kept is r:
            continue
        same = kept.score == r.score and kept.ret == r.ret
        r.included, r.duplicate_of = False, kept.path
        r.reason = (f"duplicate of {kept.path} (configuration {r.config_id}, seed {r.seed}): counted once"
                    + ("" if same else f"; its number differs ({_num(r)} here, {_num(kept)} there)"))


def _num(r: RunRecord) -> str:
    return f"score {r.score:.4g}" if r.score is not None else f"return {r.ret:.4g}"


def load_runs(paths: list[str | Path], metric: Metric) -> tuple[list[RunRecord], list[str]]:
    """Every run directory below the paths, read (load_run) and checked for duplicates, then the links and
    folders the search did not enter, as runs left out; and the given paths that do not exist."""
    skipped: list[tuple[Path, str]] = []
    dirs, missing = find_run_dirs(paths, skipped)
    runs = [load_run(d, metric) for d in dirs]
    mark_duplicates(runs)
    return runs + [RunRecord(p, NOT_SEARCHED, reason=why) for p, why in skipped], missing


BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"


@dataclass
class SweepGap:
    """The jobs a grid multirun was asked for (its multirun.yaml) that have no job directory under it."""

    root: Path
    expected: int
    missing: list[list[str]]  # each missing job as its override strings, in the sweep's order
    note: str = ""            # why the grid could not be checked, when it could not


def _job_grid(multirun: dict) -> list[list[str]]:
    """Every job of a basic-sweeper multirun, as Hydra's BasicSweeper expands it: hydra.sweeper.params then
    the command line's overrides (hydra.overrides.task), the later setting of a key winning."""
    hydra = multirun.get("hydra") or {}
    params = (hydra.get("sweeper") or {}).get("params") or {}
    arguments = ([f"{k}={v}" for k, v in params.items()]
                 + list((hydra.get("overrides") or {}).get("task") or []))
    overrides = OverridesParser.create().parse_overrides(arguments)
    return BasicSweeper.split_arguments(overrides, None)[0]


def sweep_gaps(paths: list[str | Path], run_dirs: list[Path] | None = None) -> list[SweepGap]:
    """For every grid multirun under the paths (a multirun.yaml of Hydra's basic sweeper), the jobs that have
    no job directory (.hydra/overrides.yaml) below it: not launched yet (an interrupted sweep), refused before
    training (a bad setting leaves no directory), or deleted. Other sweepers (Optuna) have no fixed grid and
    are not checked. run_dirs: the run directories already found under the paths (find_run_dirs)."""
    if run_dirs is None:
        run_dirs = find_run_dirs(paths)[0]
    launched: dict[Path, frozenset[str]] = {}
    for d in run_dirs:
        overrides, _ = hydra_overrides(d)  # an unreadable one: that job is listed as missing from its grid
        if overrides is not None:
            launched[Path(d).resolve()] = frozenset(overrides)
    gaps = []
    for here, names in _walk(paths, []):
        if "multirun.yaml" not in names:
            continue
        try:
            multirun = yaml.safe_load(read_record(here / "multirun.yaml")) or {}
            if ((multirun.get("hydra") or {}).get("sweeper") or {}).get("_target_") != BASIC_SWEEPER:
                continue
            grid = _job_grid(multirun)
        except Exception as e:  # noqa: BLE001 - a sweep whose grid cannot be expanded is reported, not fatal
            gaps.append(SweepGap(here, 0, [], f"grid not checked ({type(e).__name__}: {e})".splitlines()[0]))
            continue
        below = {jobs for d, jobs in launched.items() if here.resolve() in d.parents}
        gaps.append(SweepGap(here, len(grid), [job for job in grid if frozenset(job) not in below]))
    return gaps
