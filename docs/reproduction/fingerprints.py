"""Fingerprints of the reproduction study's datasets, or a comparison with the recorded ones.

    python docs/reproduction/fingerprints.py outputs/datasets            # compare with data_fingerprints.json
    python docs/reproduction/fingerprints.py outputs/datasets --write    # record them: data_fingerprints.json

Per file: the SHA-256 of its bytes (differs between collections: the metadata records times and paths), the
SHA-256 over its arrays in sorted key order, and `plas.data.sources.fingerprint` of its qlearning transitions
(the content key the CVAE cache uses). The last two are what two collections should share.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plas.data.fingerprints import COMPARED, measure

RECORD = Path(__file__).resolve().parent / "data_fingerprints.json"
NAMES = ("hopper-medium-replay", "hopper-medium-small", "hopper-expert-small", "hopper-medium-expert-small")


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
