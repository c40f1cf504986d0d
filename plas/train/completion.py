""""Is this run already completed?": the one answer that `plas`, plas-batched's members, a sweep's jobs and
the list launcher use. A completed run is skipped (its summary is the command's result)."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from plas.config import Config, settings_digest
from plas.data.sources import fingerprint, load_transitions
from plas.files import DamagedFile, check_torch
from plas.train.prepare import dataset_node
from plas.train.run_dir import POLICY, SUMMARY, RunRefused, load_summary
from plas.utils import resolve_path


def _check_same_data(settings: Config | DictConfig, run_dir: Path, summary: dict) -> None:
    """dataset.path is not in the settings digest (the data's content is, through its fingerprint): a
    completed run found where this command names a file of its own must have been trained on that file's
    content. (Files found by a pattern or made on first use are not read here: a skip never makes a
    dataset.)"""
    ds = dataset_node(settings)
    path = resolve_path(ds.path) if ds.path and not ds.sources and "{name}" not in ds.path else None
    if path is None or not path.is_file() or summary.get("data_fingerprint") is None:
        return
    data, _ = load_transitions(ds)
    if fingerprint(data) != summary["data_fingerprint"]:
        raise RunRefused(f"run directory {run_dir} holds a completed run on other data (data_fingerprint "
                         f"{summary['data_fingerprint']!r} there, {fingerprint(data)!r} for {path} here): "
                         "give this run another hydra.run.dir")


def completed(run_dir: Path, settings: Config | DictConfig | None = None, say: bool = False,
              digest: str | None = None) -> dict | None:
    """The summary of a completed run in run_dir (of these settings, where given), else None. A damaged
    summary.json is not trusted (with say, a line says so): the run is resumed from its checkpoint, or trained
    again; so is a completed run whose policy.pt is damaged or gone (finished again, rewriting it). A
    completed run of other settings, another seed or other data is refused (RunRefused), not returned as this
    command's result. digest: the settings' digest, where the caller has it already."""
    run_dir = Path(run_dir)
    if not (run_dir / SUMMARY).is_file():
        return None
    summary, problem = load_summary(run_dir)
    if problem is not None and say:
        print(f"[plas] {run_dir / SUMMARY}: {problem}; not trusted: the run resumes from its checkpoint "
              "(or starts again without one)", flush=True)
    if summary is None or summary.get("status") != "completed":
        return None
    if settings is not None:
        here = {"settings_digest": digest or settings_digest(settings), "seed": settings.seed}
        differ = [f"{k} {summary.get(k)!r} there, {v!r} here" for k, v in here.items() if summary.get(k) != v]
        if differ:
            raise RunRefused(f"run directory {run_dir} holds a completed run of other settings "
                             f"({'; '.join(differ)}): give this run another hydra.run.dir")
        _check_same_data(settings, run_dir, summary)
    policy_file = run_dir / POLICY
    try:
        check_torch(policy_file)
    except (DamagedFile, OSError) as e:
        if say:
            why = e.reason if isinstance(e, DamagedFile) else e.strerror or e
            print(f"[plas] {policy_file}: {why}; the run is finished again from its checkpoint (or trained "
                  "again without one)", flush=True)
        return None
    return summary
