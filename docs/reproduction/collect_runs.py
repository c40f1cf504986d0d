"""Copy the reproduction study's small result files (no checkpoints, no training logs) from its output folder
into docs/reproduction/runs/, keeping the folder layout, so that the analysis can be rebuilt from the
repository:

    python docs/reproduction/collect_runs.py [SRC (outputs/reproduction2)] [DST (docs/reproduction/runs)]

A run directory is copied once its summary.json says it completed; others are listed and skipped. The
study's log (SRC/logs/study.log: each part's start and end) is copied too, for the wall time per part.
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
    log = src / "logs" / "study.log"
    if log.is_file():
        (dst / "logs").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, dst / "logs" / "study.log")
    print(f"copied {copied} completed runs into {dst}")
    if skipped:
        print("not completed: " + ", ".join(skipped))
    return 0


if __name__ == "__main__":
    args = sys.argv[1:]
    sys.exit(main(Path(args[0] if args else "outputs/reproduction2"), *(Path(a) for a in args[1:2])))
