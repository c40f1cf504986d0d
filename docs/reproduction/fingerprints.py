"""Fingerprints of the reproduction study's datasets, or a comparison with the recorded ones.

    python docs/reproduction/fingerprints.py outputs/datasets            # compare with data_fingerprints.json
    python docs/reproduction/fingerprints.py outputs/datasets --write    # record them: data_fingerprints.json

Per file: the SHA-256 of its bytes (differs between collections: the metadata records times and paths), the
SHA-256 over its arrays in sorted key order, and `plas.data.sources.fingerprint` of its qlearning transitions
(the content key the CVAE cache uses). The last two are what two collections should share.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import h5py
import numpy as np

from plas.data.d4rl import read_hdf5, to_transitions
from plas.data.sources import fingerprint

RECORD = Path(__file__).resolve().parent / "data_fingerprints.json"
NAMES = ("hopper-medium-replay", "hopper-medium-small", "hopper-expert-small", "hopper-medium-expert-small")
COMPARED = ("arrays_sha256", "qlearning_fingerprint")


def _scalar(value):
    value = value.decode() if isinstance(value, bytes) else value
    return value.item() if hasattr(value, "item") else value


def measure(path: Path) -> dict:
    raw = read_hdf5(path)
    transitions = to_transitions(raw, "qlearning", 1000, str(path))
    arrays = hashlib.sha256()
    with h5py.File(path) as f:
        for key in sorted(f.keys()):
            if isinstance(f[key], h5py.Dataset):
                arrays.update(key.encode())
                arrays.update(np.ascontiguousarray(f[key][()]).tobytes())
        meta = {k: _scalar(f["metadata"][k][()]) for k in f["metadata"]} if "metadata" in f else {}
    keep = ("behaviour_return_mean", "episodes", "env_id", "level", "seed")
    return {"file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "arrays_sha256": arrays.hexdigest(),
            "qlearning_fingerprint": fingerprint(transitions), "rows": int(len(raw["observations"])),
            "qlearning_transitions": len(transitions), "metadata": {k: meta[k] for k in keep if k in meta}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--write", action="store_true", help=f"record the fingerprints in {RECORD.name}")
    a = ap.parse_args()
    found = {n: measure(a.folder / f"{n}.hdf5") for n in NAMES if (a.folder / f"{n}.hdf5").is_file()}
    if a.write:
        RECORD.write_text(json.dumps(found, indent=1) + "\n")
        return 0
    recorded = json.loads(RECORD.read_text())
    same = True
    for name, now in found.items():
        ok = {k: now[k] == recorded[name][k] for k in COMPARED}
        same &= all(ok.values())
        print(f"{name}: " + ", ".join(f"{k} {'same' if v else 'DIFFERENT'}" for k, v in ok.items()))
    return 0 if same and found else 1


if __name__ == "__main__":
    sys.exit(main())
