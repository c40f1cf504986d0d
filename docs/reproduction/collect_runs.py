"""Copy the reproduction study's small result files (no checkpoints, no training logs) from its output folder
into docs/reproduction/runs/, keeping the folder layout, so that the analysis can be rebuilt from the
repository:

    python docs/reproduction/collect_runs.py [outputs/reproduction]

A run directory is copied once its summary.json says it completed; others are listed and skipped.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

KEEP = ("summary.json", "eval.csv", "decoder_baseline.json", ".hydra/config.yaml", ".hydra/overrides.yaml")
HERE = Path(__file__).resolve().parent


def main(src: Path, dst: Path = HERE / "runs") -> int:
    copied, skipped = 0, []
    for summary in sorted(src.rglob("summary.json")):
        run = summary.parent
        if "checkpoints" in run.parts:
            continue
        try:
            status = json.loads(summary.read_text()).get("status")
        except ValueError:
            status = "unreadable"
        if status != "completed":
            skipped.append(f"{run.relative_to(src)} ({status})")
            continue
        for name in KEEP:
            if (run / name).is_file():
                target = dst / run.relative_to(src) / name
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(run / name, target)
        copied += 1
    print(f"copied {copied} completed runs into {dst}")
    if skipped:
        print("not completed: " + ", ".join(skipped))
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/reproduction")))
