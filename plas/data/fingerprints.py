"""A D4RL-layout file's fingerprints: what two collections of the same data share (the SHA-256 over its
arrays in sorted key order, and the qlearning transitions' content key, `plas.data.sources.fingerprint`,
which the CVAE cache uses), beside the SHA-256 of its bytes (which differs between collections: the metadata
records times and paths)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import h5py
import numpy as np

from plas.data.d4rl import read_hdf5, to_transitions
from plas.data.sources import fingerprint

# the entries two collections of the same data must share
COMPARED = ("arrays_sha256", "qlearning_fingerprint")
METADATA = ("behaviour_return_mean", "episodes", "env_id", "level", "seed")


def _scalar(value):
    value = value.decode() if isinstance(value, bytes) else value
    return value.item() if hasattr(value, "item") else value


def measure(path: Path, max_episode_steps: int = 1000) -> dict:
    """The file's fingerprints, sizes and the metadata that says what it is."""
    raw = read_hdf5(path)
    transitions = to_transitions(raw, "qlearning", max_episode_steps, str(path))
    arrays = hashlib.sha256()
    with h5py.File(path) as f:
        for key in sorted(f.keys()):
            if isinstance(f[key], h5py.Dataset):
                arrays.update(key.encode())
                arrays.update(np.ascontiguousarray(f[key][()]).tobytes())
        meta = {k: _scalar(f["metadata"][k][()]) for k in f["metadata"]} if "metadata" in f else {}
    return {"file_sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest(),
            "arrays_sha256": arrays.hexdigest(), "qlearning_fingerprint": fingerprint(transitions),
            "rows": int(len(raw["observations"])), "qlearning_transitions": len(transitions),
            "metadata": {k: meta[k] for k in METADATA if k in meta}}


def differences(measured: dict, recorded: dict) -> list[str]:
    """The compared entries in which two measurements differ (empty: the same data)."""
    return [key for key in COMPARED if measured.get(key) != recorded.get(key)]
