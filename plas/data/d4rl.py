"""D4RL-layout HDF5 files: find them, read and validate their arrays, turn them into transitions.

Two transition semantics are offered (`dataset.transitions`):
- `qlearning` (default, what the original PLAS code trained on): D4RL's `qlearning_dataset` exactly.
  next_obs = observations[i + 1], final (time-out) steps are dropped, terminals kept with done = 1.
- `next_observations`: the file's stored `next_observations`, every transition kept; a time-out is
  not a terminal, so it bootstraps (not_done = 1).
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from plas.data.transitions import MAGNITUDE_LIMIT, DatasetError, Transitions

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")


def d4rl_dirs() -> list[Path]:
    root = Path(os.environ.get("D4RL_DATASET_DIR", Path.home() / ".d4rl" / "datasets")).expanduser()
    return [root, root / "gym_mujoco_v2"]


def d4rl_file_name(name: str) -> str:
    """D4RL v2 file name of a locomotion dataset: 'hopper-medium-replay' -> 'hopper_medium_replay-v2.hdf5'."""
    return f"{name.replace('-', '_')}-v2.hdf5"


def locate(path: str | None, file_name: str | None, dataset_name: str) -> Path:
    """The file to read: an explicit path, else D4RL's cache folders under D4RL's file name."""
    if path:
        p = Path(path).expanduser()
        if p.is_file():
            return p
        if p.exists():  # (a link to one is followed: /dev/zero, a folder)
            kind = "a directory" if p.is_dir() else "not a regular file (a device, a named pipe or a socket)"
            raise DatasetError(f"dataset '{dataset_name}': {p} is {kind}; set dataset.path to a D4RL-layout "
                               "HDF5 file")
        raise DatasetError(f"dataset '{dataset_name}': file not found: {p} (set dataset.path to an existing "
                           "D4RL-layout HDF5 file)")
    file_name = file_name or d4rl_file_name(dataset_name)
    tried = [d / file_name for d in d4rl_dirs()]
    for p in tried:
        if p.is_file():
            return p
    raise DatasetError(
        f"dataset '{dataset_name}': no file found (tried {', '.join(map(str, tried))}); download it with "
        "D4RL, make one with plas-collect, or set dataset.path=/path/to/file.hdf5")


def read_hdf5(path: Path) -> dict[str, np.ndarray]:
    """Read and validate the arrays of a D4RL-layout file; every problem is a one-line DatasetError."""
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({e})") from None
    with f:
        if "complete" in f.attrs and not _is_true(f.attrs["complete"]):
            raise DatasetError(f"{path}: the file is marked incomplete (an interrupted collection); "
                               "re-run it")
        for key in REQUIRED_KEYS:
            if key not in f:
                raise DatasetError(f"{path}: missing key '{key}' (D4RL layout needs "
                                   f"{', '.join(REQUIRED_KEYS)})")
        data = {k: _read_key(f, k, path) for k in REQUIRED_KEYS}
        for key in ("timeouts", "next_observations"):
            if key in f:
                data[key] = _read_key(f, key, path)
    return validate_arrays(data, str(path))


def _is_true(flag) -> bool:
    """An HDF5 attribute as a flag: plas writes a bool; anything but a single true value counts as false."""
    flag = np.asarray(flag)
    return flag.shape == () and flag.dtype.kind in "biuf" and bool(flag)


def _read_key(f: h5py.File, key: str, path: Path) -> np.ndarray:
    """One key's array; a group, a link that leads nowhere or data that cannot be read is a DatasetError."""
    link = f.get(key, getlink=True)
    try:
        node = f[key]
    except (KeyError, OSError):  # h5py raises KeyError for a dangling soft or external link
        to = (f"{link.filename}:{link.path}" if isinstance(link, h5py.ExternalLink)
              else getattr(link, "path", "?"))
        raise DatasetError(f"{path}: key '{key}' is a link to {to}, which cannot be opened") from None
    if not isinstance(node, h5py.Dataset):
        what = "a group" if isinstance(node, h5py.Group) else f"a {type(node).__name__}"
        raise DatasetError(f"{path}: key '{key}' is {what}, not an array (D4RL layout: one array per key)")
    if node.is_virtual:
        _check_virtual_sources(node, key, path)
    try:
        return np.asarray(node[()])
    except (OSError, ValueError, TypeError) as e:  # damaged chunks, a compression filter h5py lacks
        raise DatasetError(f"{path}: key '{key}' cannot be read ({str(e).splitlines()[0]})") from None


def _check_virtual_sources(node: h5py.Dataset, key: str, path: Path) -> None:
    """A virtual dataset whose source file or array is missing reads as its fill value, without an error:
    every source must be there (a relative file name is looked for beside the file, as HDF5 does, and in the
    working directory)."""
    for src in node.virtual_sources():
        if src.file_name == ".":
            found = src.dset_name in node.file
        else:
            candidates = [p for p in (path.parent / src.file_name, Path(src.file_name)) if p.is_file()]
            found = False
            for candidate in candidates[:1]:
                try:
                    with h5py.File(candidate, "r") as other:
                        found = isinstance(other.get(src.dset_name), h5py.Dataset)
                except OSError:
                    found = False
        if not found:
            raise DatasetError(f"{path}: key '{key}' is a virtual dataset whose source {src.file_name}:"
                               f"{src.dset_name} is missing (HDF5 would read fill values in its place)")


def _dtype_words(dtype: np.dtype) -> str:
    if dtype.kind in "SUO":
        return f"strings or objects (dtype {dtype})"
    if dtype.kind == "c":
        return f"complex numbers (dtype {dtype})"
    if dtype.kind == "V":
        return f"{'compound records' if dtype.names else 'opaque bytes'} (dtype {dtype})"
    return f"values of dtype {dtype}"


# bool, signed and unsigned integers, floats: the dtypes whose values are numbers the float32 tensors can hold
NUMERIC_KINDS = "biuf"


def validate_arrays(data: dict[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    for key, arr in data.items():
        if arr.dtype.kind not in NUMERIC_KINDS:
            raise DatasetError(f"{where}: key '{key}' holds {_dtype_words(arr.dtype)}; D4RL layout needs "
                               "real numbers (floats, integers or booleans)")
    for key in ("observations", "actions") + (("next_observations",) if "next_observations" in data else ()):
        if data[key].ndim != 2:
            raise DatasetError(f"{where}: key '{key}' must be 2-D (N, dim), got shape {data[key].shape}")
        if data[key].shape[1] == 0:
            raise DatasetError(f"{where}: key '{key}' has width 0 (shape {data[key].shape}); it needs at "
                               "least one column")
    n = len(data["observations"])
    if n < 2:
        raise DatasetError(f"{where}: key 'observations' has {n} rows; a dataset needs at least 2")
    for key in ("rewards", "terminals", "timeouts"):
        if key in data:
            arr = data[key]
            if arr.ndim == 2 and arr.shape[1] == 1:
                arr = arr[:, 0]
            if arr.ndim != 1:
                raise DatasetError(f"{where}: key '{key}' must have shape (N,) or (N, 1), got "
                                   f"{data[key].shape}")
            data[key] = arr
    for key, arr in data.items():
        if len(arr) != n:
            raise DatasetError(f"{where}: key '{key}' has {len(arr)} rows but 'observations' has {n}")
    if "next_observations" in data and data["next_observations"].shape[1] != data["observations"].shape[1]:
        raise DatasetError(f"{where}: key 'next_observations' has width "
                           f"{data['next_observations'].shape[1]}, 'observations' has "
                           f"{data['observations'].shape[1]}")
    for key, arr in data.items():
        _check_finite(arr, key, where)
    for key in ("terminals", "timeouts"):
        if key in data:
            flags = data[key]
            bad = ~((flags == 0) | (flags == 1))
            if bad.any():
                raise DatasetError(f"{where}: key '{key}' must hold 0/1 (or false/true) values; "
                                   f"{int(bad.sum())} rows hold others (e.g. {flags[bad][0].item()!r})")
    for key in ("observations", "next_observations"):
        if key in data:
            big = max(abs(float(data[key].max())), abs(float(data[key].min())))  # no copy of a large array
            if big > MAGNITUDE_LIMIT:
                raise DatasetError(f"{where}: key '{key}' has values up to {big:.3g} in magnitude, beyond "
                                   f"{MAGNITUDE_LIMIT:.0e}, where the networks' squared values overflow "
                                   "float32 and training cannot stay finite (rescale the observations)")
    return data


def _rows(bad: np.ndarray) -> int:
    """How many rows of a boolean array of flags hold at least one True."""
    return int(bad.any(axis=tuple(range(1, bad.ndim))).sum()) if bad.ndim > 1 else int(bad.sum())


def _check_finite(arr: np.ndarray, key: str, where: str) -> None:
    """Every value finite, also once cast to float32 (what training uses): a float64 value beyond float32's
    range would become inf there."""
    if arr.dtype.kind != "f":
        return
    finite = np.isfinite(arr)
    if not finite.all():
        raise DatasetError(f"{where}: key '{key}' has NaN or inf values in {_rows(~finite)} rows")
    if arr.dtype.itemsize > 4:
        with np.errstate(over="ignore"):
            too_big = ~np.isfinite(arr.astype(np.float32))
        if too_big.any():
            raise DatasetError(f"{where}: key '{key}' has values beyond float32's range (|x| > 3.4e38) in "
                               f"{_rows(too_big)} rows")


def episode_ends(data: dict[str, np.ndarray], max_episode_steps: int | None) -> np.ndarray:
    """Boolean (N,): True where a step is the last of a time-limited episode (D4RL's 'final' step)."""
    if "timeouts" in data:
        return data["timeouts"].astype(bool)
    final = np.zeros(len(data["observations"]), dtype=bool)
    if max_episode_steps:
        # D4RL's counter, quirk included: after a terminal it restarts at 1 (reset to 0, then incremented).
        t = 0
        terminals = data["terminals"].astype(bool)
        for i in range(len(final)):
            final[i] = t == max_episode_steps - 1
            if final[i]:
                t = 0
                continue
            t = 1 if terminals[i] else t + 1
    return final


def qlearning_transitions(data: dict[str, np.ndarray], max_episode_steps: int | None) -> Transitions:
    """D4RL's `qlearning_dataset`: i over 0..N-2, next = obs[i+1], final steps dropped, terminals kept."""
    obs = data["observations"]
    n = len(obs)
    final = episode_ends(data, max_episode_steps)
    keep = ~final[: n - 1]
    idx = np.nonzero(keep)[0]
    f32 = np.float32
    return Transitions(obs[idx].astype(f32), data["actions"][idx].astype(f32),
                       data["rewards"][idx].astype(f32), obs[idx + 1].astype(f32),
                       data["terminals"][idx].astype(f32))


def stored_next_transitions(data: dict[str, np.ndarray], where: str) -> Transitions:
    if "next_observations" not in data:
        raise DatasetError(f"{where}: dataset.transitions=next_observations needs key 'next_observations', "
                           "which the file lacks (use dataset.transitions=qlearning)")
    f32 = np.float32
    return Transitions(data["observations"].astype(f32), data["actions"].astype(f32),
                       data["rewards"].astype(f32), data["next_observations"].astype(f32),
                       data["terminals"].astype(f32))


def to_transitions(data: dict[str, np.ndarray], mode: str, max_episode_steps: int | None,
                   where: str) -> Transitions:
    if mode == "qlearning":
        return qlearning_transitions(data, max_episode_steps)
    if mode == "next_observations":
        return stored_next_transitions(data, where)
    raise DatasetError(f"dataset.transitions must be 'qlearning' or 'next_observations', got '{mode}'")
