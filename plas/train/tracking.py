"""Experiment tracking: what a run writes to its own files (train_log.jsonl, eval.csv, decoder_baseline.json)
also goes to the trackers the logger group enables (TensorBoard, MLflow, W&B; docs/TRACKING.md), with the
same prefixed names, the resolved settings as hyper-parameters and the settings digest.

A tracker is a convenience beside the run's files, never a reason to lose a run: one that fails (a server
gone, a disk full) is reported in one line and dropped, and training goes on. A sweep's jobs (or
plas-batched's members) form one group: the MLflow experiment and the W&B group are named after the sweep's
directory, and MLflow's default file store lives there. `tracking.json` in the run directory keeps the
trackers' run ids, so a resumed run continues its MLflow and W&B runs instead of starting new ones."""

from __future__ import annotations

import json
import os
import sys
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import is_dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from plas.config import Config
from plas.utils import atomic_write_json, file_lock, resolve_path

# the `tracking` extra: torch's writer needs the tensorboard package (cheap to import, unlike the others)
try:
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams as tensorboard_hparams
except ImportError:
    SummaryWriter = tensorboard_hparams = None

TRACKING = "tracking.json"  # the trackers' run ids, for a resumed run
EVAL_METRICS = ("eval/return", "eval/normalized_score")  # what TensorBoard's hparams view compares runs by
AXES = ("cvae", "policy")  # each phase counts its own steps; evaluations are at policy steps
FINISHED = {"completed": "FINISHED", "pruned": "KILLED"}  # MLflow's end states; any other status: FAILED


def flat_settings(tree: dict, prefix: str = "") -> dict[str, Any]:
    """{'policy': {'tau': 0.005}} -> {'policy.tau': 0.005}; a list of groups of settings by index
    (dataset.sources.0.path), a list of values as its text."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flat_settings(value, f"{name}."))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for i, item in enumerate(value):
                flat.update(flat_settings(item, f"{name}.{i}."))
        else:
            flat[name] = str(value) if isinstance(value, list) else value
    return flat


class Identity:
    """What every tracker records of a run: its name and group, its settings (nested and flat), its digest."""

    def __init__(self, cfg: Config | DictConfig, run_dir: Path, digest: str, fingerprint: str,
                 group_dir: Path | None):
        self.run_dir = Path(run_dir)
        self.group_dir = None if group_dir is None else Path(group_dir)
        self.group = cfg.logger.group or (self.group_dir.name if self.group_dir is not None else None)
        here, group = self.run_dir.resolve(), None if group_dir is None else self.group_dir.resolve()
        # a sweep's job: its path in the sweep directory (hopper-medium/seed=0, trial-0003); a run alone: its
        # dir
        inside = group is not None and here.is_relative_to(group)
        self.name = str(here.relative_to(group)) if inside else here.name
        # (a DictConfig of the same values for the typed settings: their nested and flattened form)
        tree = OmegaConf.structured(cfg) if is_dataclass(cfg) else cfg
        self.settings = OmegaConf.to_container(tree, resolve=True, throw_on_missing=False)
        self.settings.pop("hydra", None)
        self.tags = {"settings_digest": digest, "data_fingerprint": fingerprint}
        self.flat = {**flat_settings(self.settings), **self.tags}


# ---- the trackers: each has log(metrics, step, axis) and finish(status) ------------------------------------
class TensorBoard:
    """Event files: scalars by tag, the settings in TensorBoard's hparams view and as text."""

    name = "tensorboard"

    def __init__(self, cfg: Config | DictConfig, who: Identity, saved: dict):
        where = cfg.logger.tensorboard.dir
        log_dir = (who.run_dir / "tensorboard" if where is None
                   else resolve_path(where) / (who.group or "") / who.name)
        self.writer = SummaryWriter(log_dir=str(log_dir), flush_secs=30)
        values = {k: v if isinstance(v, (bool, int, float, str)) else str(v) for k, v in who.flat.items()}
        experiment, start, self.end = tensorboard_hparams(values, dict.fromkeys(EVAL_METRICS, 0.0))
        self.writer.file_writer.add_summary(experiment)
        self.writer.file_writer.add_summary(start)
        self.writer.add_text("settings", "```\n" + OmegaConf.to_yaml(who.settings) + "```")
        self.writer.add_text("settings_digest", who.tags["settings_digest"])
        self.record = {"log_dir": str(log_dir)}

    def log(self, metrics: dict[str, float], step: int, axis: str) -> None:
        for key, value in metrics.items():
            self.writer.add_scalar(key, value, step)

    def finish(self, status: str) -> None:
        self.writer.add_text("status", status)
        self.writer.file_writer.add_summary(self.end)
        self.writer.close()


def file_store(uri: str | None, who: Identity) -> Path | None:
    """The directory of MLflow's file store that a tracking URI names (null: mlruns/ in the group's directory,
    else in the run directory; file:/... ; a plain path), None for a database or a server."""
    if uri is None:
        return ((who.group_dir or who.run_dir) / "mlruns").resolve()
    if uri.startswith("file:"):
        return Path(urllib.parse.unquote(urllib.parse.urlparse(uri).path)).resolve()
    if ":" not in uri and uri != "databricks":  # MLflow reads a bare path as a file store too
        return resolve_path(uri)
    return None


class MLflow:
    """One MLflow run (by its client, not the fluent API: batched members log to several runs at once)."""

    name = "mlflow"

    def __init__(self, cfg: Config | DictConfig, who: Identity, saved: dict):
        from mlflow.entities import Metric, Param
        from mlflow.tracking import MlflowClient

        self.Metric = Metric
        settings = cfg.logger.mlflow
        store = file_store(settings.tracking_uri, who)
        uri = settings.tracking_uri if store is None else store.as_uri()
        if store is not None:
            # MLflow 3 keeps the file store in maintenance mode and refuses it unless asked; it is the one
            # store that needs no server and no database schema set-up (seconds per store).
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
            store.mkdir(parents=True, exist_ok=True)
        self.client = MlflowClient(tracking_uri=uri)
        run_id = saved.get("run_id") if saved.get("tracking_uri") == uri else None
        if run_id is not None and self._exists(run_id):
            self.client.update_run(run_id, status="RUNNING")
        else:
            experiment = self._experiment(settings.experiment or who.group or "plas", store)
            tags = {**who.tags, **({"group": who.group} if who.group else {})}
            run_id = self.client.create_run(experiment, run_name=who.name, tags=tags).info.run_id
            params = [Param(k, str(v)) for k, v in who.flat.items()]
            for i in range(0, len(params), 100):  # MLflow takes at most 100 parameters per call
                self.client.log_batch(run_id, params=params[i:i + 100])
        self.run_id = run_id
        self.record = {"tracking_uri": uri, "run_id": run_id}

    def _exists(self, run_id: str) -> bool:
        try:
            self.client.get_run(run_id)
        except Exception:  # MlflowException: the store no longer has it (deleted, another store)
            return False
        return True

    def _experiment(self, name: str, store: Path | None) -> str:
        """The experiment's id, made by the first job of a group; parallel jobs take turns on a file store
        (which does not check names itself), a database or server refuses the second maker (then look
        again)."""
        def get_or_create() -> str:
            found = self.client.get_experiment_by_name(name)
            if found is not None:
                return found.experiment_id
            try:
                return self.client.create_experiment(name)
            except Exception:
                found = self.client.get_experiment_by_name(name)
                if found is None:
                    raise
                return found.experiment_id
        if store is None:
            return get_or_create()
        with file_lock(store / ".plas-experiments.lock"):
            return get_or_create()

    def log(self, metrics: dict[str, float], step: int, axis: str) -> None:
        now = int(time.time() * 1000)
        self.client.log_batch(self.run_id, metrics=[self.Metric(k, v, now, step) for k, v in metrics.items()])

    def finish(self, status: str) -> None:
        self.client.set_tag(self.run_id, "status", status)
        self.client.set_terminated(self.run_id, FINISHED.get(status, "FAILED"))


class Wandb:
    """One W&B run; each phase's metrics against its own step (W&B's steps must only go up)."""

    name = "wandb"

    def __init__(self, cfg: Config | DictConfig, who: Identity, saved: dict):
        import wandb

        settings = cfg.logger.wandb
        where = who.run_dir if settings.dir is None else resolve_path(settings.dir)
        where.mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(
            project=settings.project, entity=settings.entity, group=who.group, name=who.name, dir=str(where),
            mode=settings.mode, config={**who.settings, **who.tags}, id=saved.get("id"),
            resume="allow" if saved.get("id") else None, reinit="create_new",
            # the console is plas's: W&B's capture would wrap stdout once per run (batched members: several)
            settings=wandb.Settings(console="off"))
        for axis in AXES:
            self.run.define_metric(f"{axis}_step")
        self.defined: set[str] = set()
        self.record = {"id": self.run.id, "dir": str(where)}

    def log(self, metrics: dict[str, float], step: int, axis: str) -> None:
        for key in metrics.keys() - self.defined:
            self.run.define_metric(key, step_metric=f"{axis}_step")
            self.defined.add(key)
        self.run.log({**metrics, f"{axis}_step": step})

    def finish(self, status: str) -> None:
        self.run.summary["status"] = status
        self.run.finish(exit_code=0 if status in FINISHED else 1)


TRACKERS: dict[str, Callable[[DictConfig, Identity, dict], Any]] = {
    "tensorboard": TensorBoard, "mlflow": MLflow, "wandb": Wandb}


# ---- the run's side ----------------------------------------------------------------------------------------
class Tracking:
    """The trackers of one run, fed what the run writes to its files. With none enabled, every call does
    nothing."""

    def __init__(self, trackers: list | None = None):
        self.trackers = list(trackers or [])

    @classmethod
    def open(cls, cfg: Config | DictConfig, run_dir: Path, digest: str, fingerprint: str,
             group_dir: Path | None = None) -> Tracking:
        """The trackers cfg.logger enables, for the run in run_dir; group_dir is the directory of its sweep
        (or of plas-batched's members), None for a run on its own."""
        names = [name for name in TRACKERS if getattr(cfg.logger, name).enabled]
        if not names:
            return cls()
        who = Identity(cfg, run_dir, digest, fingerprint, group_dir)
        path = Path(run_dir) / TRACKING
        try:
            saved = json.loads(path.read_text()) if path.is_file() else {}
        except (OSError, ValueError):  # unreadable: the trackers start new runs
            saved = {}
        tracking = cls()
        for name in names:
            try:
                tracking.trackers.append(TRACKERS[name](cfg, who, saved.get(name, {})))
            except Exception as e:
                _dropped(name, "could not start", e)
        if tracking.trackers:
            atomic_write_json({t.name: t.record for t in tracking.trackers}, path)
        return tracking

    def _each(self, what: str, call: Callable[[Any], None]) -> None:
        for tracker in list(self.trackers):
            try:
                call(tracker)
            except Exception as e:
                self.trackers.remove(tracker)
                _dropped(tracker.name, what, e)

    def _log(self, metrics: dict[str, float | None], step: int, axis: str) -> None:
        present = {k: float(v) for k, v in metrics.items() if v is not None}  # no score without references
        if present and self.trackers:
            self._each("logging", lambda t: t.log(present, step, axis))

    def log_train(self, phase: str, step: int, values: dict[str, float]) -> None:
        """A train_log.jsonl row: the phase's losses (train/...) at that phase's step."""
        self._log(values, step, phase)

    def log_eval(self, step: int, row: dict) -> None:
        """An eval.csv row: eval/return (the mean over the episodes), eval/return_std,
        eval/normalized_score."""
        self._log({"eval/return": row["return_mean"], "eval/return_std": row["return_std"],
                   "eval/normalized_score": row["normalized_score"]}, step, "policy")

    def log_baseline(self, baseline: dict) -> None:
        """The decoder baseline (z = 0, after the CVAE phase), at policy step 0."""
        self._log({"eval/decoder_bc_return": baseline["return_mean"],
                   "eval/decoder_bc_normalized_score": baseline["normalized_score"]}, 0, "policy")

    def finish(self, status: str, summary: dict) -> None:
        """The run ended (summary.json): the mean of the last k evaluations (eval/last_k_return,
        eval/last_k_normalized_score) at the last policy step, then each tracker records the status and
        closes; later calls do nothing."""
        self._log({"eval/last_k_return": summary.get("last_k_return"),
                   "eval/last_k_normalized_score": summary.get("last_k_normalized_score")},
                  int(summary.get("policy_steps_done") or 0), "policy")
        trackers, self.trackers = self.trackers, []
        for tracker in trackers:
            try:
                tracker.finish(status)
            except Exception as e:
                _dropped(tracker.name, "finishing", e)


def _dropped(name: str, what: str, e: Exception) -> None:
    first = str(e).splitlines()[0] if str(e) else ""
    print(f"[plas] logger.{name}: {what} failed ({type(e).__name__}: {first}); "
          "this tracker is off for the rest of the run (the run's own files are complete)", file=sys.stderr,
          flush=True)
