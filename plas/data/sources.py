"""From a `dataset` config to validated transitions: locate (or make) the file(s), read, concatenate.

Where the files are is the dataset's source (`dataset.source`, the source group conf/source): `d4rl` reads
the files the dataset config names; `local` / `local-small` read the copies plas-collect makes, the file
pattern `dataset.path` (`${data_dir}/{name}.hdf5`) with `{name}` the dataset's D4RL name or each source's."""

from __future__ import annotations

import hashlib
from pathlib import Path

import h5py
import numpy as np
from omegaconf import DictConfig

from plas.config import CONFIG_DIR
from plas.data import minari
from plas.data.collect.recipe import LEVELS, collect_for_dataset, load_config
from plas.data.d4rl import locate, read_hdf5, to_transitions
from plas.data.d4rl_write import make_random_dataset
from plas.data.scores import reference_scores
from plas.data.transitions import DatasetError, Transitions, check_action_box
from plas.utils import resolve_path, unwritable


def reference_returns(ds: DictConfig, announce: bool = False) -> tuple[float, float] | None:
    """(REF_MIN, REF_MAX) for a dataset config: explicit dataset.ref_*, else a Minari dataset's metadata, else
    D4RL's by name; None when there are none (runs then report no normalised score)."""
    if ds.ref_min_score is not None:
        return float(ds.ref_min_score), float(ds.ref_max_score)
    if ds.minari_id and not ds.path:  # the Minari dataset's metadata, else D4RL's by name
        found = minari.references(ds)
        if found is not None and announce:
            print(f"[plas] reference returns {found[0]} from the {found[1]}", flush=True)
        return found[0] if found else None
    try:
        return reference_scores(str(ds.name))
    except KeyError:
        return None



def _abs(path: str | None) -> str | None:
    return str(resolve_path(path)) if path else None


# The local sources of the source group (conf/source/*.yaml; the other one, d4rl, reads the files the dataset
# names): what each appends to plas-collect's file name and to the name runs record (so that analysis never
# pools local data with D4RL's). The longer suffix first: old_dataset_spelling tries them in this order.
LOCAL_SOURCES = {"local-small": ("-small", "-small-local"), "local": ("", "-local")}


def old_dataset_spelling(name: str) -> str | None:
    """The new spelling of a `dataset=` option that named a local copy before the source group existed (the
    former conf/dataset/*-local.yaml files), for the one-line refusal of the old one:
    'hopper-medium-replay-local' -> 'dataset=hopper-medium-replay source=local', 'hopper-medium-small-local'
    -> 'dataset=hopper-medium source=local-small'; None for any other name."""
    for source, (_, suffix) in LOCAL_SOURCES.items():
        base = name[: -len(suffix)]
        if name.endswith(suffix) and (Path(CONFIG_DIR) / "dataset" / f"{base}.yaml").is_file():
            return f"dataset={base} source={source}"
    return None


def _fill(pattern: str, name: str) -> str:
    return pattern.replace("{name}", name)


def _local_levels(ds: DictConfig) -> list[tuple[str, str]]:
    """(D4RL name, plas-collect level) of each file a local source reads, after checking that plas-collect
    makes it (one line naming the dataset and the source if not)."""
    source, env, level = str(ds.source), ds.env, ds.level
    what = f"{env}-{level}" if env and level else str(ds.name)
    refuse = f"dataset '{what}' has no source={source}: "
    envs = list(load_config().envs)
    if env not in envs:
        raise DatasetError(refuse + f"plas-collect makes the {', '.join(envs)} datasets only "
                                    "(docs/DATASETS.md)")
    names = [str(s.name) for s in ds.sources] if ds.sources else [f"{env}-{level}"]
    out = []
    for name in names:
        lvl = name[len(env) + 1:] if name.startswith(f"{env}-") else ""
        if lvl not in LEVELS:
            raise DatasetError(refuse + f"'{name}' is not a level plas-collect makes ({', '.join(LEVELS)})")
        if source == "local-small" and lvl == "medium-replay":
            raise DatasetError(refuse + "plas-collect's medium-replay has one size (the SAC run's replay "
                               "data up to its medium point): use source=local")
        out.append((name, lvl))
    return out


def _local_file(ds: DictConfig, name: str, level: str, pattern: str) -> Path:
    """The local file of one D4RL name: the pattern filled in; if missing, one line with the plas-collect
    command that writes it."""
    path = Path(_fill(pattern, name))
    if path.is_file():
        return path
    small = LOCAL_SOURCES[str(ds.source)][0]
    default = resolve_path(load_config().data_dir) / f"{name}{small}.hdf5"  # where plas-collect writes it
    where = ("" if path == default else f" data_dir={path.parent}" if path.name == default.name
             else f" out={path}")
    raise DatasetError(f"dataset '{ds.name}': {path} is missing; make it with `plas-collect env={ds.env} "
                       f"level={level}{' size=small' if small else ''}{where}` (docs/DATASETS.md)")


def source_files(ds: DictConfig) -> list[tuple[str, Path]]:
    """(name, file) for each source of the dataset, making a missing file first where `generate` says how."""
    if ds.source in LOCAL_SOURCES:
        return _local_files(ds)
    if ds.sources:
        if ds.path:
            raise DatasetError(f"dataset '{ds.name}': set either dataset.path or dataset.sources, not both")
        return [_minari_dir(s) or (str(s.name), locate(_abs(s.get("path")), s.get("d4rl_file"), str(s.name)))
                for s in ds.sources]
    if _minari_dir(ds):
        return [_minari_dir(ds)]
    if ds.hdf5_mismatch:  # an HDF5 whose observation layout is not the eval env's
        raise DatasetError(f"dataset '{ds.name}': HDF5 files are refused here: {ds.hdf5_mismatch}")
    path = _abs(ds.path)
    if path and not Path(path).is_file() and ds.generate:
        generate(ds, Path(path))
    return [(str(ds.name), locate(path, ds.d4rl_file, str(ds.name)))]


def _local_files(ds: DictConfig) -> list[tuple[str, Path]]:
    """A local source's files: plas-collect's copy of the dataset, or of each of its sources
    (medium-expert-b), at the path pattern; an explicit path of a source (dataset.sources.N.path) is read as
    it is."""
    levels = _local_levels(ds)
    pattern = _abs(ds.path)
    if not pattern:
        raise DatasetError(f"dataset '{ds.name}': source={ds.source} needs dataset.path (conf/source/"
                           f"{ds.source}.yaml sets it)")
    if ds.sources:
        if "{name}" not in pattern:
            raise DatasetError(f"dataset '{ds.name}': set either dataset.path or dataset.sources, not both "
                               "(or a dataset.path pattern with {name}, filled in with each source's name)")
        suffix = LOCAL_SOURCES[str(ds.source)][1]
        return [(f"{name}{suffix}", locate(_abs(s.path), None, str(s.name)) if s.get("path")
                 else _local_file(ds, name, lvl, pattern))
                for (name, lvl), s in zip(levels, ds.sources, strict=True)]
    [(name, lvl)] = levels
    if "{name}" not in pattern:  # a file of the user's own (dataset.path=FILE)
        return [(str(ds.name), locate(pattern, None, str(ds.name)))]
    return [(str(ds.name), _local_file(ds, name, lvl, pattern))]


def _minari_dir(src: DictConfig) -> tuple[str, Path] | None:
    """(name, folder) of a local Minari dataset where the source names a `minari_id` and no `path`."""
    if not src.get("minari_id") or src.get("path"):
        return None
    return str(src.name), minari.dataset_dir(str(src.minari_id), str(src.name))


def generate(ds: DictConfig, path: Path) -> None:
    gen = ds.generate
    problem = unwritable(path.parent)
    if problem:
        raise DatasetError(f"dataset '{ds.name}': {path} is missing and cannot be made there: {problem}")
    if gen.collect is not None:  # D4RL's recipe with a SAC behaviour agent (plas-collect's settings)
        collect_for_dataset(ds, path)
        return
    if gen.level != "random":
        raise DatasetError(f"dataset '{ds.name}': dataset.generate.level '{gen.level}' is not one plas can "
                           "make here (only 'random')")
    if not ds.env_id:
        raise DatasetError(f"dataset '{ds.name}': dataset.generate needs dataset.env_id")
    print(f"[plas] dataset {ds.name}: {path} is missing; making it ({gen.transitions} transitions, "
          f"{gen.level} actions in {ds.env_id})", flush=True)
    make_random_dataset(path, str(ds.env_id), int(gen.transitions), int(gen.seed), int(ds.max_episode_steps))


def load_transitions(ds: DictConfig) -> tuple[Transitions, list[str]]:
    """All sources, read with the configured semantics and concatenated (each source handled on its own, so
    no transition ever spans two sources). Returns the transitions and the files read."""
    parts, files = [], []
    for (name, path), src in zip(source_files(ds), ds.sources or [ds], strict=True):
        if _minari_dir(src):
            part = minari.load(ds, src)
        else:
            raw = read_hdf5(path)
            check_env(ds, name, path)
            part = to_transitions(raw, str(ds.transitions), ds.max_episode_steps, str(path))
        parts.append(check_action_box(part, float(ds.max_action), bool(ds.clip_actions), str(path)))
        files.append(str(path))
        if parts[0].obs_dim != parts[-1].obs_dim or parts[0].action_dim != parts[-1].action_dim:
            raise DatasetError(f"dataset '{ds.name}': source '{name}' ({path}) has obs/action dims "
                               f"{parts[-1].obs_dim}/{parts[-1].action_dim}, the first source has "
                               f"{parts[0].obs_dim}/{parts[0].action_dim}")
    data = parts[0] if len(parts) == 1 else Transitions.concatenate(parts)
    for key, actual in (("obs_dim", data.obs_dim), ("action_dim", data.action_dim)):
        expected = ds.get(key)
        if expected is not None and expected != actual:
            raise DatasetError(f"dataset '{ds.name}': {', '.join(files)} has {key.replace('_dim', '')} size "
                               f"{actual}, but dataset.{key} is {expected}")
    if len(data) == 0:
        raise DatasetError(f"dataset '{ds.name}': {', '.join(files)} yields no transitions")
    return data, files


def file_metadata(path: Path) -> dict:
    """The file's `metadata/*` scalars (plas-collect writes env_id, level, behaviour returns, ...)."""
    out = {}
    with h5py.File(path, "r") as f:
        group = f.get("metadata")
        for key in group if isinstance(group, h5py.Group) else ():
            try:
                node = group[key]
                value = node[()] if isinstance(node, h5py.Dataset) and node.shape == () else None
            # a dangling link, a damaged or unreadable entry
            except (KeyError, OSError, ValueError, TypeError):
                raise DatasetError(f"{path}: key 'metadata/{key}' cannot be read (a link that leads nowhere "
                                   "or damaged data)") from None
            if value is not None:  # bytes that are not UTF-8 are kept readable, never a crash
                out[key] = value.decode(errors="backslashreplace") if isinstance(value, bytes) else value
    return out


def check_env(ds: DictConfig, name: str, path: Path) -> None:
    """A file that names the env it was collected in must match dataset.env_id (one clear line if not)."""
    made_in = file_metadata(path).get("env_id")
    if ds.env_id and made_in and str(made_in) != str(ds.env_id):
        raise DatasetError(f"dataset '{ds.name}': source '{name}' ({path}) was collected in {made_in}, but "
                           f"dataset.env_id is {ds.env_id}")


def behaviour_returns(ds: DictConfig, files: list[str]) -> dict | None:
    """The data's behaviour return per file, from the files' metadata (plas-collect and the generated files
    record it): {"returns": [...], "normalized_scores": [...] or None}; None when a file carries none."""
    try:
        values = [file_metadata(Path(f)).get("behaviour_return_mean") for f in files]
    except (OSError, DatasetError):  # the files are read (and refused in one line) before training
        return None
    values = [float(v) for v in values
              if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool)]
    if len(values) != len(files) or not values or not all(np.isfinite(values)):
        return None
    ref = reference_returns(ds)
    scores = [100.0 * (v - ref[0]) / (ref[1] - ref[0]) for v in values] if ref else None
    return {"returns": values, "normalized_scores": scores}


def behaviour_line(ds: DictConfig, files: list[str]) -> str | None:
    """'behaviour return R (normalised S)' of the data, from the files' metadata (None when they carry
    none)."""
    found = behaviour_returns(ds, files)
    if found is None:
        return None
    values = found["returns"]
    rets = ", ".join(f"{v:.1f}" for v in values)
    score = f" (normalised {', '.join(f'{s:.1f}' for s in found['normalized_scores'])})" \
        if found["normalized_scores"] else ""
    what = "behaviour return of the data" if len(values) == 1 else "behaviour returns of the sources"
    return f"{what} {rets}{score}"


def fingerprint(data: Transitions) -> str:
    """Content hash of the transitions: the CVAE cache key depends on the data, not on where it lives."""
    h = hashlib.blake2b(digest_size=16)
    for arr in (data.observations, data.actions, data.rewards, data.next_observations, data.terminals):
        h.update(np.ascontiguousarray(arr).tobytes())
        h.update(str(arr.shape).encode())
    return h.hexdigest()
