"""The config tree outside a Hydra app: composing conf/ (tests, plas-batched, sweeps), Hydra's group listings
from one copy of its repository, the settings digest of a run and the identity of a sweep. Needs no schema:
plas.config (the schema and its checks) re-exports these names."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import is_dataclass
from pathlib import Path
from typing import Any

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra.core.global_hydra import GlobalHydra
from hydra.core.object_type import ObjectType
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


# ---- composing the config tree outside an app --------------------------------------------------------------
def config_context():
    """Hydra initialised on conf/ for a block of several `compose` calls outside an app."""
    return initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3")


def compose(overrides: Sequence[str] = (), config_name: str = "config",
            return_hydra_config: bool = False) -> DictConfig:
    """The config `plas OVERRIDES` would run with, composed outside a Hydra app (tests, plas-batched,
    sweeps)."""
    if GlobalHydra.instance().is_initialized():  # inside an app or another initialize: reuse its search path
        return hydra_compose(config_name, overrides=list(overrides), return_hydra_config=return_hydra_config)
    with config_context():
        return hydra_compose(config_name, overrides=list(overrides), return_hydra_config=return_hydra_config)


def _hydra_ready():
    """Hydra initialised on conf/ (its group options, sweeps/ included through the search-path plugin),
    unless it already is (inside an app or another initialize)."""
    return nullcontext() if GlobalHydra.instance().is_initialized() else config_context()


@contextmanager
def listing_groups_once() -> Iterator[None]:
    """Within the block, Hydra's config loader lists a group's options from one copy of its config repository:
    it copies the whole repository (the schema, Hydra's own configs) for each group it lists, and `plas
    --help` lists over a hundred (seconds), check_overrides a few per override. Read-only: the copy is what a
    listing would make each time (the search path does not change within a command)."""
    original = ConfigLoaderImpl.get_group_options
    copies: dict[tuple, Any] = {}

    def get_group_options(self, group_name: str, results_filter: ObjectType | None = ObjectType.CONFIG,
                          config_name: str | None = None, overrides: list[str] | None = None) -> list[str]:
        key = (id(self), config_name, tuple(overrides or ()))
        if key not in copies:
            copies[key] = self._parse_overrides_and_create_caching_repo(config_name, list(overrides or ()))[1]
        return copies[key].get_group_options(group_name, results_filter)

    ConfigLoaderImpl.get_group_options = get_group_options
    try:
        yield
    finally:
        ConfigLoaderImpl.get_group_options = original


# Keys that do not change a run's results: where files go, how often the log and checkpoints are written,
# which experiment trackers also receive the metrics (logger), which
# of two implementations that agree to float rounding runs, and the hardware. The seed is recorded beside the
# digest (runs that differ only in it are seeds of one configuration). The data's location is not a setting
# of the result either: its content is, through the data fingerprint recorded beside the digest. `cuda_graph`
# neither: a replayed graph runs the uncaptured step's kernels in the same order on the same tensors, and its
# random draws continue the same streams (the buffer's generator is registered with the graph), so the
# results are the uncaptured step's to float rounding (tests/test_cuda.py compares them wherever CUDA exists).
NOT_IN_DIGEST = ("seed", "device", "flush_denormals", "log", "checkpoint", "logger", "cvae_cache_dir",
                 "data_dir", "cvae_lock_timeout", "cvae.impl", "policy.impl", "cvae.cuda_graph",
                 "policy.cuda_graph", "dataset.path", "dataset.sources.path", "hydra", "sweep")


# Keys added to the schema after runs were made with it: each counts in the digest only where it is not at its
# default, so that the digests (and sweep directories) of runs made before it stay what they were.
ADDED_LATER = {"cvae.size_rule": None}


def _drop(tree: Any, parts: list[str]) -> None:
    """Delete the key `parts` from a container tree; a list on the way applies it to each item."""
    for node in tree if isinstance(tree, list) else [tree]:
        if isinstance(node, dict) and parts[0] in node:
            if len(parts) > 1:
                _drop(node[parts[0]], parts[1:])
            else:
                del node[parts[0]]


def settings_digest(cfg: Any, exclude: Sequence[str] = ()) -> str:
    """A short hash of every setting that changes a run's results (all but NOT_IN_DIGEST and `exclude`):
    runs with the same digest differ only in their seed. A sweep's directory names hash the settings its jobs
    share by passing the swept keys as `exclude`."""
    if is_dataclass(cfg):
        cfg = OmegaConf.structured(cfg)
    tree = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    for key in (*NOT_IN_DIGEST, *exclude):
        _drop(tree, key.split("."))
    for key, default in ADDED_LATER.items():
        section, _, name = key.rpartition(".")
        if tree.get(section, {}).get(name, default) == default:
            _drop(tree, key.split("."))
    text = json.dumps(tree, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---- a sweep's identity ------------------------------------------------------------------------------------
SWEEP_DIGEST = "plas.sweep_digest"  # the resolver sweeps/sweep/*.yaml name their fixed directory tree with


def sweep_axes(params: Any, overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """A sweep's task overrides as its sweeper takes them (`hydra.sweeper.params`, then the command line,
    which wins for the same key): its axes (the keys swept in either; a plain command-line value that narrows
    a swept key is still that axis) and the fixed overrides, the same for every job."""
    parser = OverridesParser.create()
    merged: dict[str, str] = {}
    axes: list[str] = []
    for line in [f"{k}={v}" for k, v in (params or {}).items()] + list(overrides):
        o = parser.parse_override(line)
        if o.is_hydra_override():
            continue
        key = o.key_or_group + (f"@{o.package}" if o.package else "")
        merged[key] = line
        if o.is_sweep_override() and key not in axes:
            axes.append(key)
    return axes, [line for key, line in merged.items() if key not in axes]


def sweep_digest(params: Any, overrides: Sequence[str], config_name: str = "config") -> str:
    """The identity of the settings a sweep's jobs share: settings_digest of the config composed from its
    fixed overrides, every axis left at its default. Narrowing or widening an axis keeps it (a narrowed run
    lands in the full sweep's tree); any other setting (experiment=debug, policy.steps=50) changes it."""
    _, fixed = sweep_axes(params, overrides)
    return settings_digest(compose(fixed, config_name))


def _sweep_digest_resolver(*, _root_: DictConfig) -> str:
    # Resolved first on the sweep's own config (the sweeper reads hydra.sweep.dir before it launches anything)
    # and kept in that config's resolver cache, which Hydra copies into every job's config (load_sweep_config,
    # as for ${now:...}): all jobs get the sweep's value, never one computed from their own axis values.
    # (OmegaConf's use_cache does not combine with _root_, hence the cache by hand.)
    cache = OmegaConf.get_cache(_root_).setdefault(SWEEP_DIGEST, {})
    if "" not in cache:
        hc = _root_.hydra
        params = hc.sweeper.get("params")
        params = OmegaConf.to_container(params, resolve=True) if params is not None else {}
        cache[""] = sweep_digest(params, list(hc.overrides.task), str(hc.job.config_name))
    return cache[""]


if not OmegaConf.has_resolver(SWEEP_DIGEST):
    OmegaConf.register_new_resolver(SWEEP_DIGEST, _sweep_digest_resolver)


# ---- an Optuna search's seeds ------------------------------------------------------------------------------
SEEDS_LABEL = "plas.seeds_label"  # sweeps/sweep/optuna-mla.yaml names its study with it


def trial_seeds(seed: int, seeds_per_trial: int) -> list[int]:
    """The seeds every trial of an Optuna search trains on (`hydra.sweeper.seeds_per_trial` K): seed,
    seed + 1, ..., seed + K - 1."""
    return [int(seed) + k for k in range(int(seeds_per_trial))]


def seeds_label(seed: Any, seeds_per_trial: Any = 1) -> str:
    """'seed0' for one seed per trial (the name a study had before seeds_per_trial), 'seeds0-2' for three (a
    count below 1 is the sweeper's to refuse)."""
    seeds = trial_seeds(int(seed), max(1, int(seeds_per_trial)))
    return f"seed{seeds[0]}" if len(seeds) == 1 else f"seeds{seeds[0]}-{seeds[-1]}"


if not OmegaConf.has_resolver(SEEDS_LABEL):
    OmegaConf.register_new_resolver(SEEDS_LABEL, seeds_label)
