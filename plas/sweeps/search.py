"""Optuna searches run by Hydra: the search space from Hydra's sweep syntax, the study (storage, sampler,
pruner), the sweeper's ask-launch-tell loop, and the job-side hook that reports evaluations and prunes.

A password in the storage URL never reaches a record: the sweeper shows the URL masked, records and hands its
trials the URL without the password, and passes the password to them in the environment (PASSWORD_ENV)."""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import logging
import os
import random
import shlex
import socket
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
import sqlalchemy.exc
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, RangeSweep
from hydra.core.utils import JobStatus
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf, open_dict, read_write
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState
from sqlalchemy.engine import make_url

from plas.config import sweep_digest
from plas.config_tree import trial_seeds
from plas.sweeps.aggregate import AGGREGATES, aggregate, describe, has_scipy
from plas.train.interrupt import Interrupted
from plas.train.loop import Pruned
from plas.train.run_dir import configuration
from plas.utils import MASK, first_line, mask_secrets

log = logging.getLogger(__name__)
# Heartbeats, retries and Trial(study, trial_id) are marked experimental; they are what multi-worker needs.
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
# Optuna's heartbeats are made for Study.optimize; the sweeper records them itself for its in-flight trials.
warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")

SWEEPER_TARGET = "hydra_plugins.plas_optuna_sweeper.optuna_sweeper.PlasOptunaSweeper"
PRUNERS = {
    "median": optuna.pruners.MedianPruner, "percentile": optuna.pruners.PercentilePruner,
    "hyperband": optuna.pruners.HyperbandPruner, "successive_halving": optuna.pruners.SuccessiveHalvingPruner,
    "threshold": optuna.pruners.ThresholdPruner, "nop": optuna.pruners.NopPruner,
}


class AskTellGridSampler(optuna.samplers.GridSampler):
    """Optuna's GridSampler calls study.stop() once the grid is used up, which only works inside
    study.optimize; the sweeper asks and tells, and checks is_exhausted() itself before each ask."""

    def after_trial(self, study, trial, state, values) -> None:
        pass


# Re-queues a failed trial (Optuna >= 4.9 names it RetryHeartbeatStaleTrialCallback, the old name warns).
RETRY = (getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None)
         or optuna.storages.RetryFailedTrialCallback)
SAMPLERS = {"tpe": optuna.samplers.TPESampler, "random": optuna.samplers.RandomSampler,
            "grid": AskTellGridSampler}
# A trial whose job really ran and failed carries this user attribute; a trial failed by the heartbeat check
# (its worker died) does not, so it does not count towards n_trials and is re-run.
ERROR_ATTR = "plas_error"
# A trial stopped by Ctrl-C / SIGTERM: failed with this user attribute (the signal, where the run stopped) and
# re-queued; like a dead worker's, it does not count towards n_trials.
INTERRUPTED_ATTR = "plas_interrupted"
DIR_ATTR = "plas_dir"  # each trial's run directory (absolute), recorded when it is launched
WORKER_ATTR = "plas_worker"  # the sweeper process that launched it (WORKER)
# What a study searches with, recorded when it is created and checked when it is continued: the digest of the
# settings its trials share (all but the searched keys) and the objective.
IDENTITY_ATTRS = ("plas_settings_digest", "plas_objective")
# A study whose trials train on K > 1 seeds (hydra.sweeper.seeds_per_trial) records them too: every trial of
# it trains on these seeds (paired), and a continued study with others is refused. (A one-seed study records
# none, as before.)
SEEDS_ATTR = "plas_seeds"
# each member's score (plas_seed<S>) and their aggregate (plas_mean, ...), per trial of K > 1 seeds;
# trials.csv names them seed<S>, mean, std, lcb, ci_low, ci_high
MEMBER_ATTR = "plas_seed"
AGGREGATE_ATTRS = ("mean", "std", "lcb", "ci_low", "ci_high")
BEST_FILE = "best.yaml"  # in the sweep directory, for a study of K > 1 seeds: the winner's overrides
CONFIGURATION_ATTR = "plas_configuration"  # each trial's run: '<settings digest>/<data fingerprint>'
# What one run of a trial records about itself: its re-run (the same trial again) starts without them.
RUN_ATTRS = (ERROR_ATTR, INTERRUPTED_ATTR, WORKER_ATTR, CONFIGURATION_ATTR)
STUDY_FILE = "study.json"  # in the sweep directory: the study whose trial directories it holds
WORKER = f"{socket.gethostname()}:{os.getpid()}"  # which sweeper process ran a trial
# A password given in the storage URL reaches the trials through this environment variable, never through
# their recorded settings (PostgreSQL's PGPASSWORD, ~/.pgpass and service files work as usual with a URL
# without one).
PASSWORD_ENV = "PLAS_OPTUNA_PASSWORD"
# The pip package of each SQLAlchemy driver a storage URL may name; plain `postgresql://` is psycopg
# (version 3) in SQLAlchemy 2.1, `postgresql+psycopg2://` the older driver.
DRIVER_PACKAGES = {"psycopg": "psycopg[binary]", "psycopg2": "psycopg2-binary", "pg8000": "pg8000",
                   "mysqldb": "mysqlclient", "pymysql": "PyMySQL", "mysqlconnector": "mysql-connector-python"}


CONNECT_TIMEOUT = 10  # seconds a PostgreSQL server gets to answer each of make_storage's 6 tries


class SearchError(ValueError):
    """A bad search setting, reported before any trial starts."""


# ---- search space ------------------------------------------------------------------------------------
def _distribution(key: str, override) -> BaseDistribution:
    """The Optuna distribution of a sweep; one that holds no value (`choice()`, `range(3, 1)`,
    `interval(3, 1)`, a log scale from 0) is a SearchError naming the parameter."""
    try:
        return _sweep_distribution(key, override)
    except (ValueError, HydraException) as e:
        if isinstance(e, SearchError):
            raise
        raise SearchError(f"search parameter '{key}': {override.input_line!r} holds no value to search "
                          f"({first_line(e)})") from None


def _sweep_distribution(key: str, override) -> BaseDistribution:
    value = override._value  # the parsed sweep (ChoiceSweep / RangeSweep / IntervalSweep)
    if isinstance(value, (ChoiceSweep, RangeSweep)):
        return CategoricalDistribution(list(override.sweep_iterator()))
    if isinstance(value, IntervalSweep):
        log_scale = "log" in value.tags
        # Hydra parses interval bounds as floats; tag(int, interval(8, 64)) for integers
        if "int" in value.tags:
            return IntDistribution(int(value.start), int(value.end), log=log_scale)
        return FloatDistribution(float(value.start), float(value.end), log=log_scale)
    raise SearchError(f"search parameter '{key}': unsupported sweep {override.input_line!r}")


def search_space(params: dict[str, str],
                 arguments: list[str]) -> tuple[dict[str, BaseDistribution], list[str]]:
    """`hydra.sweeper.params` plus the command line (which wins for the same key): a sweep value
    (`interval(0.25, 3)`, `choice(0.5, 1, 2, 3)`, `tag(log, interval(...))`, `tag(int, interval(...))`,
    `range(...)`, `a,b,c`) is searched,
    a plain value is passed unchanged to every trial."""
    parser = OverridesParser.create()
    merged: dict[str, str] = {}
    for line in [f"{k}={v}" for k, v in (params or {}).items()] + list(arguments):
        try:
            merged[parser.parse_override(line).get_key_element()] = line
        except HydraException as e:  # e.g. choice(): Hydra refuses an empty choice while parsing it
            raise SearchError(f"search parameter '{line.partition('=')[0]}': {line!r} holds no value to "
                              f"search ({first_line(e)})") from None
    space, fixed = {}, []
    for key, line in merged.items():
        override = parser.parse_override(line)
        if override.is_sweep_override():
            space[key] = _distribution(key, override)
        else:
            fixed.append(line)
    if not space:
        raise SearchError("the Optuna sweeper has nothing to search: give hydra.sweeper.params or a sweep on "
                          "the command line, e.g. 'policy.max_latent_action=interval(0.25,3.0)'")
    return space, fixed


def _override_value(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str) and any(c in value for c in " ,'\"()[]{}=:"):
        return "'" + value.replace("'", "\\'") + "'"
    return str(value)


# ---- study -------------------------------------------------------------------------------------------
def _kwargs(node: DictConfig | dict) -> tuple[str, dict]:
    d = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)
    return str(d.pop("name")), d


def make_pruner(node) -> optuna.pruners.BasePruner:
    name, kw = _kwargs(node)
    if name not in PRUNERS:
        raise SearchError(f"setting 'hydra.sweeper.pruner.name' must be one of {sorted(PRUNERS)}, got "
                          f"{name!r}")
    return PRUNERS[name](**kw)


def batch_seed(seed: int, n_trials: int) -> int:
    """The sampler's seed for a study that holds n_trials trials: a continued study does not draw its first
    trials' values again, and the same command on the same study draws the same ones."""
    return int.from_bytes(hashlib.sha256(f"{seed}/{n_trials}".encode()).digest()[:4], "little")


def make_sampler(node, space: dict[str, BaseDistribution], n_trials: int = 0) -> optuna.samplers.BaseSampler:
    """The configured sampler; a seed is combined with the number of trials the study holds (batch_seed)."""
    name, kw = _kwargs(node)
    if name not in SAMPLERS:
        raise SearchError(f"setting 'hydra.sweeper.sampler.name' must be one of {sorted(SAMPLERS)}, got "
                          f"{name!r}")
    if kw.get("seed") is not None:
        kw["seed"] = batch_seed(int(kw["seed"]), n_trials)
    if name == "grid":
        continuous = [k for k, d in space.items() if not isinstance(d, CategoricalDistribution)]
        if continuous:
            raise SearchError(f"the grid sampler needs discrete values (choice(...)), but {continuous} are "
                              "ranges")
        kw["search_space"] = {k: list(d.choices) for k, d in space.items()}
    return SAMPLERS[name](**kw)


def storage_url(storage: str | None, sweep_dir: Path) -> str:
    """null = an SQLite file in the sweep directory (embedded: nothing to start)."""
    if storage:
        return str(storage)
    return f"sqlite:///{(Path(sweep_dir) / 'optuna.db').resolve()}"


def without_password(url: str) -> tuple[str, str | None]:
    """(the URL without its password, the password or None)."""
    try:
        parsed = make_url(url)
    except sqlalchemy.exc.ArgumentError:
        raise SearchError("setting 'hydra.sweeper.storage': not an SQLAlchemy URL: "
                          f"{mask_secrets(url)!r}") from None
    if parsed.password is None:
        return url, None
    # (URL.set(password=None) keeps the password: None means "unchanged" there)
    return parsed._replace(password=None).render_as_string(hide_password=False), str(parsed.password)


def connection_url(url: str) -> str:
    """The URL a process connects with: a URL without a password gets $PLAS_OPTUNA_PASSWORD where it is set
    (as the sweeper sets it for its trials); otherwise the driver's own means apply (libpq: PGPASSWORD,
    ~/.pgpass, a service file)."""
    password = os.environ.get(PASSWORD_ENV)
    if not password or url.startswith("sqlite"):
        return url
    parsed = make_url(url)
    return (url if parsed.password is not None
            else parsed.set(password=password).render_as_string(hide_password=False))


def missing_driver(url: str, e: ImportError) -> SearchError:
    """The one line for a storage URL whose SQLAlchemy driver is not installed."""
    driver = make_url(url).get_driver_name()
    module = getattr(e, "name", None) or getattr(e.__cause__, "name", None) or driver
    package = DRIVER_PACKAGES.get(driver, module)
    return SearchError(f"setting 'hydra.sweeper.storage' ({mask_secrets(url)}): its driver '{driver}' "
                       f"(module '{module}') is not installed: pip install '{package}'")


def check_driver(url: str) -> None:
    """The URL's SQLAlchemy dialect and driver can be loaded: checked before the search touches anything."""
    try:
        make_url(url).get_dialect().import_dbapi()
    except sqlalchemy.exc.NoSuchModuleError:
        raise SearchError(f"setting 'hydra.sweeper.storage' ({mask_secrets(url)}): SQLAlchemy knows no "
                          f"database '{make_url(url).drivername}' (e.g. postgresql://, mysql+pymysql://, "
                          "sqlite:///)") from None
    except ImportError as e:
        raise missing_driver(url, e) from None


def make_storage(url: str, heartbeat_interval: int | None = None, grace_period: int | None = None,
                 max_retries: int | None = None) -> optuna.storages.RDBStorage:
    """The study's storage; a driver that is not installed is a SearchError naming the pip package."""
    shown, url = url, connection_url(url)
    engine_kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {"pool_pre_ping": True}
    # a host that does not answer: refused after the retries below, not hours
    if url.startswith("postgresql"):
        engine_kwargs["connect_args"] = {"connect_timeout": CONNECT_TIMEOUT}
    retry = None
    if heartbeat_interval and max_retries:
        retry = RETRY(max_retry=max_retries, inherit_intermediate_values=True)
    for attempt in range(6):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs,
                                              heartbeat_interval=heartbeat_interval,
                                              grace_period=grace_period, heartbeat_stale_trial_callback=retry)
        except ImportError as e:
            raise missing_driver(shown, e) from None
        except sqlalchemy.exc.DBAPIError as e:
            # Workers starting together on a fresh database race to create Optuna's tables (PostgreSQL:
            # duplicate type "studydirection"; SQLite: UNIQUE constraint failed: alembic_version); the loser
            # finds them made on its next try. An SQLite file that is not a database, or cannot be
            # opened, stays so.
            if attempt == 5 or (url.startswith("sqlite") and _lasting(e)):
                raise storage_error(shown, e) from None
            time.sleep(0.5 + random.random())
    raise AssertionError("unreachable")


# SQLite's errors for a file that no retry will mend (garbage, truncated, a directory, unreadable,
# out of space)
LASTING_SQLITE_ERRORS = ("not a database", "unable to open", "malformed", "disk i/o error", "readonly",
                         "database or disk is full")


def _lasting(e: sqlalchemy.exc.DBAPIError) -> bool:
    return any(words in str(e.orig).lower() for words in LASTING_SQLITE_ERRORS)


def storage_error(url: str, e: sqlalchemy.exc.SQLAlchemyError) -> SearchError:
    """The one line for a study database that cannot be used: garbage or truncated, a directory, unreadable, a
    server that does not answer."""
    why = first_line(getattr(e, "orig", None) or e)
    return SearchError(f"setting 'hydra.sweeper.storage' ({mask_secrets(url)}): cannot use the study's "
                       f"database: {mask_secrets(why)}")


def counts_towards_budget(t: optuna.trial.FrozenTrial) -> bool:
    return t.state in (TrialState.COMPLETE, TrialState.PRUNED) or (
        t.state == TrialState.FAIL and ERROR_ATTR in t.user_attrs)


def requeue(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> int | None:
    """Queue the same trial again, as Optuna's RETRY callback does for a dead worker's (its system
    attributes `failed_trial` / `retry_history`, so retried_trial_number() names the original and the re-run
    uses its directory; its evaluations so far), without what its last run recorded (RUN_ATTRS). The number of
    the queued trial."""
    again = copy.deepcopy(trial)
    again.user_attrs = {k: v for k, v in trial.user_attrs.items() if k not in RUN_ATTRS}
    RETRY(max_retry=None, inherit_intermediate_values=True)(study, again)
    for t in reversed(study.get_trials(deepcopy=False, states=(TrialState.WAITING,))):
        if t.system_attrs.get("retry_history", [])[-1:] == [trial.number]:
            return t.number
    return None


def check_study_identity(study: optuna.Study, identity: dict[str, str], name: str, url: str) -> None:
    """A continued study must search with the same settings and objective (IDENTITY_ATTRS): a 50-step debug
    search is never added to a 3,000-step study of the same name. A new study records them."""
    keys = (*IDENTITY_ATTRS, SEEDS_ATTR)
    have = {k: study.user_attrs.get(k) for k in keys}
    if have == {k: identity.get(k) for k in keys}:
        return
    if all(v is None for v in have.values()) and not study.get_trials(deepcopy=False):
        for k, v in identity.items():
            study.set_user_attr(k, v)
        return
    if have[SEEDS_ATTR] != identity.get(SEEDS_ATTR):
        def seeds(v):
            return "one seed per trial" if v is None else f"seeds {', '.join(map(str, v))}"
        raise SearchError(f"study '{name}' in {url} trains every trial on {seeds(have[SEEDS_ATTR])}; "
                          f"this command on {seeds(identity.get(SEEDS_ATTR))}: a study keeps its seeds (its "
                          "trials are paired); give the study's seed and hydra.sweeper.seeds_per_trial, or "
                          "set a new hydra.sweeper.study_name")
    theirs = ", ".join(f"{k} {have[k]}" for k in IDENTITY_ATTRS)
    mine = ", ".join(f"{k} {identity[k]}" for k in IDENTITY_ATTRS)
    raise SearchError(f"study '{name}' in {url} was searched with {theirs}; this command has {mine}: its "
                      "trials are not added to that study (the default study_name carries the settings "
                      "digest; or set a new hydra.sweeper.study_name)")


# ---- the sweeper's loop ------------------------------------------------------------------------------
class Search:
    """Ask a batch of trials, launch them with whatever launcher is configured, tell Optuna the outcome;
    until the study holds n_trials finished trials (COMPLETE, PRUNED or FAIL), counting other workers'."""

    def __init__(self, sweeper, arguments: list[str]):
        self.s = sweeper
        cfg = sweeper.config
        self.space, self.fixed = search_space(sweeper.params, arguments)
        self.sweep_dir = Path(str(cfg.hydra.sweep.dir))
        self.url = storage_url(sweeper.storage, self.sweep_dir)  # what the sweeper connects with
        self.shown = mask_secrets(self.url)  # what it prints
        self.recorded, self.password = without_password(self.url)  # what its config and its trials record
        check_driver(self.url)
        if self.password is not None:
            self._record_without_password(cfg)
        if int(sweeper.n_trials) < 1 or int(sweeper.n_jobs) < 1:
            raise SearchError("settings 'hydra.sweeper.n_trials' and 'hydra.sweeper.n_jobs' must be >= 1")
        self.sampler = make_sampler(sweeper.sampler, self.space)
        self.pruner = make_pruner(sweeper.pruner)
        self.in_flight: set[int] = set()  # trial ids asked by this sweeper and not told yet
        self.requeued: list[str] = []  # what an interruption re-queued, for the last line
        self._stop = threading.Event()
        k = getattr(sweeper, "seeds_per_trial", 1)
        self.k = 1 if k is None else int(k)
        self.how = str(getattr(sweeper, "objective_aggregate", "mean"))
        self.level = float(getattr(sweeper, "confidence", 0.9))
        self.seeds = self._check_seeds(cfg)
        objective = str(sweeper.objective) if self.k == 1 else describe(self.how, self.level,
                                                                          str(sweeper.objective))
        self.identity = {IDENTITY_ATTRS[0]: sweep_digest(sweeper.params, arguments,
                                                         str(cfg.hydra.job.config_name)),
                         IDENTITY_ATTRS[1]: objective}
        if self.k > 1:
            self.identity[SEEDS_ATTR] = self.seeds

    def _check_seeds(self, cfg: DictConfig) -> list[int]:
        """The seeds every trial trains on; the settings of K seeds checked before anything is written."""
        if self.k < 1:
            raise SearchError(f"setting 'hydra.sweeper.seeds_per_trial' must be >= 1, got {self.k}")
        if self.how not in AGGREGATES:
            raise SearchError(f"setting 'hydra.sweeper.objective_aggregate' must be one of "
                              f"{', '.join(AGGREGATES)}, got {self.how!r}")
        if not 0 < self.level < 1:
            raise SearchError(f"setting 'hydra.sweeper.confidence' must be between 0 and 1, got {self.level}")
        if self.how == "lcb" and self.k < 2:
            raise SearchError("setting 'hydra.sweeper.objective_aggregate=lcb' needs "
                              "hydra.sweeper.seeds_per_trial >= 2 (a bound over one seed has no spread)")
        if self.how == "lcb" and not has_scipy():
            raise SearchError("setting 'hydra.sweeper.objective_aggregate=lcb' needs scipy (its t quantile): "
                              "pip install 'plas[analysis]'")
        if self.k > 1 and "seed" in self.space:
            raise SearchError("search parameter 'seed': with hydra.sweeper.seeds_per_trial > 1 every trial "
                              "trains on the seeds seed, ..., seed + K - 1; give one seed=N")
        return trial_seeds(int(cfg.seed), self.k) if self.k > 1 else []  # (a one-seed study records none)

    def _seeds_said(self) -> str:
        if self.k == 1:
            return ""
        return (f"; each trial on seeds {', '.join(map(str, self.seeds))} (one batched process), judged by "
                f"{self.identity[IDENTITY_ATTRS[1]]}")

    def _claim_sweep_dir(self) -> None:
        """The sweep directory holds one study's trial directories (trial-NNNN): a second study there would
        find the first one's runs in its trials' directories."""
        try:
            theirs = json.loads((self.sweep_dir / STUDY_FILE).read_text())
        except (OSError, ValueError):
            return
        if isinstance(theirs, dict) and theirs.get("study_name") != str(self.s.study_name):
            digest = IDENTITY_ATTRS[0]
            raise SearchError(f"hydra.sweep.dir {self.sweep_dir} holds the trials of study "
                              f"'{theirs.get('study_name')}' ({digest} {theirs.get(digest)}); this search is "
                              f"study '{self.s.study_name}' ({digest} {self.identity[digest]}): give it its "
                              "own hydra.sweep.dir")

    def _record_sweep_dir(self) -> None:
        (self.sweep_dir / STUDY_FILE).write_text(json.dumps({"study_name": str(self.s.study_name),
                                                             **self.identity}, indent=1))

    def _record_without_password(self, cfg: DictConfig) -> None:
        """The sweep's config (saved as multirun.yaml, and what every job is composed from, its hydra.yaml
        included) names the storage without the password: in its value and in the command line's override."""
        key = "hydra.sweeper.storage"

        def hidden(override: str) -> str:
            if override.split("=", 1)[0].lstrip("+") == key:
                return f"{key}={_override_value(self.recorded)}"
            return mask_secrets(override)

        with read_write(cfg), open_dict(cfg):
            cfg.hydra.sweeper.storage = self.recorded
            cfg.hydra.overrides.hydra = [hidden(o) for o in cfg.hydra.overrides.hydra]

    def _check_same_space(self, study: optuna.Study) -> None:
        """A continued study must search the same space (Optuna refuses a changed distribution mid-study)."""
        for t in study.get_trials(deepcopy=False):
            for key, dist in t.distributions.items():
                if key not in self.space:
                    continue
                try:
                    optuna.distributions.check_distribution_compatibility(dist, self.space[key])
                except ValueError:
                    raise SearchError(
                        f"study '{self.s.study_name}' in {self.shown} searched '{key}' over {dist}, this "
                        f"command over {self.space[key]}: keep the search space to continue the study, or "
                        "set a new hydra.sweeper.study_name") from None

    def _heartbeats(self) -> None:
        """Jobs do not heartbeat themselves (they may run on other machines): the sweeper, alive while its
        trials run, does it for them; a dead sweeper's trials go stale and are failed (and retried)."""
        while not self._stop.wait(max(1, int(self.s.heartbeat_interval) // 2)):
            for trial_id in list(self.in_flight):
                try:
                    self.storage.record_heartbeat(trial_id)
                except Exception as e:  # a transient database error must not kill the sweep
                    log.warning(f"heartbeat for trial {trial_id} failed: {e}")

    def run(self) -> list:
        s = self.s
        if type(s.launcher).__name__ == "ListLauncher":  # hydra/launcher=list: describe, touch no study
            print(f"[plas-optuna] would run study '{s.study_name}' ({IDENTITY_ATTRS[0]} "
                  f"{self.identity[IDENTITY_ATTRS[0]]}) in {self.shown} up to {s.n_trials} trials, "
                  f"{s.n_jobs} at a time, searching {', '.join(f'{k}={d}' for k, d in self.space.items())}"
                  f"{' with ' + ' '.join(self.fixed) if self.fixed else ''}; sampler {s.sampler.name}, "
                  f"pruner {s.pruner.name}{self._seeds_said()}; nothing was run", flush=True)
            return []
        self.sweep_dir.mkdir(parents=True, exist_ok=True)  # the default SQLite file lives there
        self._claim_sweep_dir()
        if self.password is not None:  # for the trials (launchers pass the environment on to their jobs)
            os.environ[PASSWORD_ENV] = self.password
        self.storage = make_storage(self.url, s.heartbeat_interval, s.grace_period, s.max_retries)
        OmegaConf.save(s.config, self.sweep_dir / "multirun.yaml")
        try:
            study = optuna.create_study(study_name=str(s.study_name), storage=self.storage,
                                        sampler=self.sampler, pruner=self.pruner, direction=str(s.direction),
                                        load_if_exists=True)
        except sqlalchemy.exc.SQLAlchemyError as e:  # (a truncated SQLite file opens, then fails here)
            raise storage_error(self.shown, e) from None
        check_study_identity(study, self.identity, str(s.study_name), self.shown)
        self._check_same_space(study)
        self._record_sweep_dir()
        print(f"[plas-optuna] study '{s.study_name}' in {self.shown}: {len(study.trials)} trials so far, "
              f"target {s.n_trials}; searching {', '.join(f'{k}={d}' for k, d in self.space.items())}"
              f"{self._seeds_said()}", flush=True)
        hb = None
        if s.heartbeat_interval:
            hb = threading.Thread(target=self._heartbeats, daemon=True)
            hb.start()
        results, poll = [], min(10, max(1, int(s.heartbeat_interval or 10)))
        try:
            while True:
                if s.heartbeat_interval:
                    optuna.storages.fail_stale_trials(study)
                trials = study.get_trials(deepcopy=False)
                done = sum(counts_towards_budget(t) for t in trials)
                others = [t for t in trials
                          if t.state == TrialState.RUNNING and t._trial_id not in self.in_flight]
                want = int(s.n_trials) - done - len(others)
                if want <= 0:
                    # wait: another worker's trials may yet fail and need a re-run
                    if others and s.heartbeat_interval:
                        time.sleep(poll)
                        continue
                    break
                if s.sampler.get("seed") is not None:  # the seed with the study's state (batch_seed)
                    study.sampler = self.sampler = make_sampler(s.sampler, self.space, len(trials))
                if isinstance(self.sampler, optuna.samplers.GridSampler) and self.sampler.is_exhausted(study):
                    print("[plas-optuna] every grid point has been tried", flush=True)
                    break
                results.extend(self._batch(study, min(int(s.n_jobs), want)))
        except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM (plas.train.interrupt): in a trial's job or here
            self._interrupted(study, e)
            raise
        finally:
            self._stop.set()
            if hb is not None:
                hb.join(timeout=5)
        self._report(study)
        return results

    def _interrupted(self, study: optuna.Study, e: KeyboardInterrupt) -> None:
        """The trials this sweeper was running are failed as interrupted and re-queued (the next invocation of
        the same command runs them again in their directories, resuming their checkpoints); trials.csv is
        written; the command's last line (plas.cli.train) says what was re-queued."""
        why = e.where() if isinstance(e, Interrupted) else "interrupted (KeyboardInterrupt)"
        for trial_id in sorted(self.in_flight):
            trial = self.storage.get_trial(trial_id)
            if trial.state == TrialState.RUNNING:  # (not one told before the signal came)
                self.requeued.append(self._fail_interrupted(study, trial, why))
        self._report(study)
        if isinstance(e, Interrupted):
            e.note = "; ".join(self.requeued) if self.requeued else "no trial was running"
            if e.run_dir is None:  # stopped in the sweeper itself, between trials
                e.run_dir, e.dir_key = self.sweep_dir, "hydra.sweep.dir"

    def _fail_interrupted(self, study: optuna.Study, trial: optuna.trial.FrozenTrial, why: str) -> str:
        self.storage.set_trial_user_attr(trial._trial_id, INTERRUPTED_ATTR, why[:2000])
        self.storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
        self.in_flight.discard(trial._trial_id)
        again = requeue(study, self.storage.get_trial(trial._trial_id))
        where = trial.user_attrs.get(DIR_ATTR, f"trial-{trial.number:04d}")
        print(f"[plas-optuna] trial {trial.number} {trial.params}: {why}; re-queued as trial {again}",
              flush=True)
        return f"trial {trial.number} re-queued as trial {again} (it resumes in {self._shown_dir(where)})"

    def _shown_dir(self, path: str) -> str:
        """A trial's directory relative to the sweep directory where it is inside it (another worker's trials
        are in that worker's sweep directory: shown whole)."""
        try:
            return str(Path(path).relative_to(self.sweep_dir.resolve()))
        except ValueError:
            return str(path)

    def _batch(self, study: optuna.Study, n: int) -> list:
        trials = []
        for _ in range(n):
            if (trials and isinstance(self.sampler, optuna.samplers.GridSampler)
                    and self.sampler.is_exhausted(study)):
                break  # the grid has fewer points left than the batch has places
            trials.append(study.ask(self.space))
            self.in_flight.add(trials[-1]._trial_id)  # no public accessor; Trial(study, trial_id) needs it
        batch = []
        for trial in trials:
            trial.set_user_attr(WORKER_ATTR, WORKER)
            retried = RETRY.retried_trial_number(self.storage.get_trial(trial._trial_id))
            # a retried trial (its worker died, or it was interrupted) runs in the original trial's directory
            # and resumes its checkpoint
            dir_number = trial.number if retried is None else retried
            trial.set_user_attr(DIR_ATTR, str(self.sweep_dir.resolve() / f"trial-{dir_number:04d}"))
            overrides = [f"{k}={_override_value(v)}" for k, v in trial.params.items()] + self.fixed + [
                f"hydra.sweeper.trial_id={trial._trial_id}", f"hydra.sweep.subdir=trial-{dir_number:04d}",
                f"hydra.sweeper.storage={_override_value(self.recorded)}",
                f"hydra.sweeper.study_name={_override_value(str(self.s.study_name))}"]
            batch.append(overrides)
        returns = self.s.launcher.launch(batch, initial_job_idx=trials[0].number)
        for trial, ret in zip(trials, returns, strict=True):
            self._tell(study, trial, ret)
            self.in_flight.discard(trial._trial_id)
        return list(returns)

    def _tell(self, study: optuna.Study, trial: optuna.trial.Trial, ret) -> None:
        objective = str(self.s.objective)
        summary = (ret.return_value
                   if ret.status == JobStatus.COMPLETED and isinstance(ret.return_value, dict) else {})
        if isinstance(ret._return_value, KeyboardInterrupt) or summary.get("status") == "interrupted":
            # The job alone was stopped (in its own process), the sweeper goes on: the trial runs again, as a
            # dead worker's does, up to max_retries times; then it counts as failed.
            frozen = self.storage.get_trial(trial._trial_id)
            if len(frozen.system_attrs.get("retry_history", [])) < int(self.s.max_retries):
                self._fail_interrupted(study, frozen,
                                       summary.get("error") or f"interrupted ({ret._return_value})")
                return
        if ret.status != JobStatus.COMPLETED:
            error = f"{type(ret._return_value).__name__}: {ret._return_value}"  # the job's exception
        elif "members" in summary:
            error = self._tell_members(study, trial, summary)
            if error is None:
                return
        else:
            if self._told_pruned(study, trial, summary):
                return
            status = summary.get("status")
            value = summary.get(objective)
            if status == "completed" and value is not None:
                study.tell(trial, float(value), skip_if_finished=True)
                print(f"[plas-optuna] trial {trial.number} {trial.params}: {objective} = {value:.3f}",
                      flush=True)
                return
            error = (summary.get("error") or f"status {status!r}") if status != "completed" else (
                f"the run has no '{objective}' (no evaluation, or no reference returns for normalising)")
        error = mask_secrets(error if self.password is None else error.replace(self.password, MASK))
        trial.set_user_attr(ERROR_ATTR, error[:2000])
        study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
        print(f"[plas-optuna] trial {trial.number} {trial.params}: failed ({error.splitlines()[0][:300]})",
              flush=True)

    @staticmethod
    def _told_pruned(study: optuna.Study, trial: optuna.trial.Trial, summary: dict) -> bool:
        """The trial's configuration recorded; a pruned trial told so (True), any other left to the caller."""
        if configuration(summary):
            trial.set_user_attr(CONFIGURATION_ATTR, configuration(summary))
        if summary.get("status") != "pruned":
            return False
        study.tell(trial, state=TrialState.PRUNED, skip_if_finished=True)
        print(f"[plas-optuna] trial {trial.number} {trial.params}: pruned", flush=True)
        return True

    def _tell_members(self, study: optuna.Study, trial: optuna.trial.Trial, summary: dict) -> str | None:
        """A trial of K seeds: its members' scores and their aggregate told (None), or why it failed."""
        objective = str(self.s.objective)
        if self._told_pruned(study, trial, summary):
            return None
        status = summary.get("status")
        if status != "completed":
            return summary.get("error") or f"status {status!r}"
        scores = {m["seed"]: m.get(objective) for m in summary["members"]}
        missing = [s for s, v in scores.items() if v is None]
        if missing:
            return (f"the member run(s) of seed {', '.join(map(str, missing))} have no '{objective}' (no "
                    "evaluation, or no reference returns for normalising)")
        for seed, value in scores.items():
            trial.set_user_attr(f"{MEMBER_ATTR}{seed}", float(value))
        agg = aggregate([float(v) for v in scores.values()], self.how, self.level, self._maximize(study))
        for key in AGGREGATE_ATTRS:
            trial.set_user_attr(f"plas_{key}", agg[key])
        study.tell(trial, float(agg["value"]), skip_if_finished=True)
        print(f"[plas-optuna] trial {trial.number} {trial.params}: {self.identity[IDENTITY_ATTRS[1]]} = "
              f"{agg['value']:.3f} (seeds {', '.join(f'{s}: {v:.3f}' for s, v in scores.items())})",
              flush=True)
        return None

    @staticmethod
    def _maximize(study: optuna.Study) -> bool:
        return study.direction == optuna.study.StudyDirection.MAXIMIZE

    def _report(self, study: optuna.Study) -> None:
        df = study.trials_dataframe(attrs=("number", "value", "state", "params", "user_attrs", "duration"))
        column = f"user_attrs_{DIR_ATTR}"
        if column in df:  # each trial's run directory, beside its number
            df.insert(1, "dir", [self._shown_dir(d) if isinstance(d, str) else "" for d in df.pop(column)])
        if self.k > 1:  # each member's score and the aggregate beside the trial's value
            names = {f"user_attrs_{MEMBER_ATTR}{s}": f"seed{s}" for s in self.seeds}
            names.update({f"user_attrs_plas_{key}": key for key in AGGREGATE_ATTRS})
            df = df.rename(columns=names)
            front = [c for c in df.columns if c in ("number", "dir", "value")]
            ours = [c for c in names.values() if c in df.columns]
            df = df[front + ours + [c for c in df.columns if c not in front + ours]]
        df.to_csv(self.sweep_dir / "trials.csv", index=False)
        where = f"all trials in {self.sweep_dir / 'trials.csv'}"
        best = best_configuration(study)
        if best is None:
            print(f"[plas-optuna] no completed trial yet; {where}", flush=True)
            return
        if self.k > 1:
            self._report_best(study, best, where)
            return
        print(f"[plas-optuna] best of {best['configurations']} configurations ({best['trials']} completed "
              f"trials): {best['params']} -> {best['value']:.3f} (mean of its {best['n']} trial(s), "
              f"{best['numbers']}; configuration {best['configuration']}); {where}", flush=True)


    def winner_overrides(self, params: dict) -> list[str]:
        """The overrides that run the winning settings with `plas` (the search's fixed overrides, its preset
        and seed left out, and the winner's values)."""
        keep = [o for o in self.fixed if o.split("=", 1)[0].lstrip("+~") not in ("sweep", "seed")]
        return keep + [f"{k}={_override_value(v)}" for k, v in params.items()]

    def _report_best(self, study: optuna.Study, best: dict, where: str) -> None:
        """best.yaml (the winner's overrides, its members' scores, the command that reruns it on fresh seeds)
        and the search's last lines."""
        overrides = self.winner_overrides(best["params"])
        fresh = trial_seeds(max(self.seeds) + 1, self.k)
        rerun = " ".join(["plas", "-m", *(shlex.quote(o) for o in overrides),
                          f"seed={','.join(map(str, fresh))}"])
        trial = study.trials[int(best["numbers"].split(",")[0].lstrip("#"))]
        members = {s: trial.user_attrs.get(f"{MEMBER_ATTR}{s}") for s in self.seeds}
        record = {"study_name": str(self.s.study_name), "objective": self.identity[IDENTITY_ATTRS[1]],
                  "direction": str(self.s.direction), "value": best["value"], "trials": best["numbers"],
                  "seeds": self.seeds, "members": members,
                  **{key: trial.user_attrs.get(f"plas_{key}") for key in AGGREGATE_ATTRS},
                  "confidence": self.level, "params": best["params"], "overrides": overrides,
                  "rerun_on_fresh_seeds": rerun}
        (self.sweep_dir / BEST_FILE).write_text(
            "# The best configuration of the study: its overrides run it with `plas OVERRIDES seed=N`\n"
            "# or `plas -m OVERRIDES seed=...`; rerun_on_fresh_seeds confirms it out of sample.\n"
            + OmegaConf.to_yaml(OmegaConf.create(record)))
        scores = ", ".join(f"{s}: {v:.3f}" for s, v in members.items() if v is not None)
        interval = ("" if record["ci_low"] is None else
                    f", {self.level:.0%} interval [{record['ci_low']:.3f}, {record['ci_high']:.3f}]")
        print(f"[plas-optuna] best of {best['configurations']} configurations ({best['trials']} completed "
              f"trials): {best['params']} -> {self.identity[IDENTITY_ATTRS[1]]} {best['value']:.3f} "
              f"({best['numbers']}; seeds {scores}{interval}); {where}; its overrides in "
              f"{self.sweep_dir / BEST_FILE}", flush=True)
        print(f"[plas-optuna] rerun the winner on fresh seeds: {rerun}", flush=True)


def best_configuration(study: optuna.Study) -> dict | None:
    """The best of the study's completed trials grouped by configuration (trials that drew the same values run
    the same settings and seed: one configuration, its value the mean of theirs), or None before any."""
    groups: dict[str, list[optuna.trial.FrozenTrial]] = {}
    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.value is not None]
    for t in done:
        groups.setdefault(t.user_attrs.get(CONFIGURATION_ATTR) or f"trial {t.number}", []).append(t)
    if not groups:
        return None
    sign = 1 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1
    key, trials = max(groups.items(), key=lambda kv: sign * sum(t.value for t in kv[1]) / len(kv[1]))
    return {"configuration": key, "params": trials[0].params,
            "value": sum(t.value for t in trials) / len(trials), "n": len(trials),
            "numbers": ", ".join(f"#{t.number}" for t in trials), "trials": len(done),
            "configurations": len(groups)}


# ---- the job's side ----------------------------------------------------------------------------------
def trial_hook(hc: DictConfig) -> Callable[[int, dict, int], None] | None:
    """For a job launched by the Optuna sweeper: a callback for each evaluation that reports it to the job's
    trial and raises plas.train.loop.Pruned when the pruner says stop. None for any other job."""
    sw = hc.sweeper
    if sw.get("_target_") != SWEEPER_TARGET or sw.get("trial_id") is None:
        return None
    study, trial, column = _job_trial(hc)

    def on_eval(step: int, row: dict, index: int) -> None:
        # Pruner steps count evaluations (index 1, 2, ...; it continues after a resume), so n_warmup_steps and
        # Hyperband's resources are in evaluations, not policy steps.
        value = row.get(column)
        if value is None:
            return
        trial.report(float(value), index)
        if trial.should_prune():
            raise Pruned(step, f"pruned by {type(study.pruner).__name__} after evaluation {index} "
                               f"(policy step {step}, {column} {value:.3f})")

    return on_eval


def _job_trial(hc: DictConfig) -> tuple[optuna.Study, optuna.trial.Trial, str]:
    """The job's study (with the sweeper's pruner: a study loaded without one silently gets Optuna's default
    MedianPruner), its trial, and the eval.csv column its objective is made of."""
    sw = hc.sweeper
    study = optuna.load_study(study_name=str(sw.study_name), storage=make_storage(str(sw.storage)),
                              pruner=make_pruner(sw.pruner))
    trial = optuna.trial.Trial(study, int(sw.trial_id))
    return study, trial, "return_mean" if str(sw.objective).endswith("return") else "normalized_score"


class MemberReports:
    """A trial of K seeds trained as one batched process: at each evaluation, once every member has been
    evaluated, the trial reports the aggregate of their scores (the study's objective_aggregate: mean or
    lcb) and raises plas.train.loop.Pruned when the pruner says stop, so the pruner compares
    configurations, not seeds. (Where a member stopped early, diverged, the trial fails: nothing more is
    reported; where some members were already complete, a re-run trial, its earlier reports stand.)"""

    def __init__(self, trial, pruner_name: str, column: str, how: str, level: float, maximize: bool,
                 seeds: list[int]):
        self.trial, self.pruner_name, self.column = trial, pruner_name, column
        self.how, self.level, self.maximize, self.seeds = how, level, maximize, seeds
        self.values: dict[int, dict[int, float | None]] = {}  # evaluation index -> member -> score
        self.runs: list = []

    def watch(self, runs: list) -> None:
        """plas.train.batched.run_batched's watch: each member's evaluations come here."""
        self.runs = runs
        if len(runs) != len(self.seeds):
            return  # a re-run with some members complete: the study holds their reports already
        for k, run in enumerate(runs):
            run.on_eval = functools.partial(self.on_eval, k)

    def on_eval(self, k: int, step: int, row: dict, index: int) -> None:
        values = self.values.setdefault(index, {})
        values[k] = row.get(self.column)
        if len(values) < len(self.runs):
            return  # the other members' evaluations at this step come next
        del self.values[index]
        if any(v is None for v in values.values()) or any(r.state.status != "running" for r in self.runs):
            return
        value = aggregate([float(values[j]) for j in range(len(self.runs))], self.how, self.level,
                          self.maximize)["value"]
        self.trial.report(float(value), index)
        if self.trial.should_prune():
            raise Pruned(step, f"pruned by {self.pruner_name} after evaluation {index} (policy step {step}, "
                               f"{describe(self.how, self.level, self.column)} over seeds "
                               f"{', '.join(map(str, self.seeds))} {value:.3f})")


def member_reports(hc: DictConfig, seeds: list[int]) -> MemberReports:
    """For a job of the Optuna sweeper whose trial trains K seeds: its MemberReports."""
    sw = hc.sweeper
    study, trial, column = _job_trial(hc)
    return MemberReports(trial, type(study.pruner).__name__, column, str(sw.objective_aggregate),
                         float(sw.confidence), str(sw.direction) == "maximize", seeds)
