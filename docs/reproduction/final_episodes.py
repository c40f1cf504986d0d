"""The final policy's episodes of each completed study run, and its critic's last value estimate, written
beside the run's committed files (docs/reproduction/runs/<run>/final_episodes.json):

    python docs/reproduction/final_episodes.py [SRC (outputs/reproduction2)] [DST (docs/reproduction/runs)]

SRC is the study's output folder (the full run directories: policy.pt, train_log.jsonl). For each completed
run there, `plas-eval RUN --json` evaluates the final policy again on the run's own episodes (same env, reset
seeds): its returns must equal the run's final evaluation, and it adds what eval.csv does not keep, each
episode's length. The critic's value is train_log.jsonl's last `train/q1_mean` (the mean of Q1(s, pi(s)) over
the last logged training batch). Runs that already have the file in DST are skipped (resumable); the data is
read from $PLAS_DATA_DIR as for training. report.py turns the files into the episodes.<dataset>.<cell>
numbers.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from omegaconf import OmegaConf

from plas.common import atomic_write_json

HERE = Path(__file__).resolve().parent
NAME = "final_episodes.json"


def last_q(train_log: Path) -> tuple[int, float]:
    """(step, train/q1_mean) of the last policy-phase row of a run's train_log.jsonl."""
    step, q = -1, math.nan
    for line in train_log.read_text().splitlines():
        row = json.loads(line)
        if row.get("phase") == "policy" and "train/q1_mean" in row:
            step, q = int(row["step"]), float(row["train/q1_mean"])
    return step, q


def evaluate(run: Path) -> dict:
    """The run's final evaluation again, by plas-eval (one torch thread): its JSON object."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "eval.json"
        proc = subprocess.run(["plas-eval", str(run), "--json", str(out)], capture_output=True, text=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=1800)
        if proc.returncode != 0:
            raise RuntimeError(f"plas-eval {run} failed: {proc.stderr.strip().splitlines()[-1:]}")
        return json.loads(out.read_text())


def main(src: Path, dst: Path = HERE / "runs") -> int:
    done = 0
    for summary in sorted(src.rglob("summary.json")):
        run = summary.parent
        if "checkpoints" in run.parts or json.loads(summary.read_text()).get("status") != "completed":
            continue
        target = dst / run.relative_to(src) / NAME
        if target.is_file() or not target.parent.is_dir():  # done already, or not a committed run
            continue
        ev = evaluate(run)
        final = ev["run_final_evaluation"]
        if not math.isclose(ev["return_mean"], final["return_mean"], rel_tol=1e-9, abs_tol=1e-9):
            raise RuntimeError(f"{run}: plas-eval gave {ev['return_mean']}, the run's final evaluation "
                               f"{final['return_mean']}: not the same episodes")
        step, q = last_q(run / "train_log.jsonl")
        discount = float(OmegaConf.load(run / ".hydra" / "config.yaml").policy.discount)
        record = {"returns": ev["returns"], "episode_lengths": ev["episode_lengths"],
                  "max_episode_steps": ev["max_episode_steps"], "env_id": ev["env_id"],
                  "final_step": final["step"], "q1_mean": q, "q1_step": step, "discount": discount}
        atomic_write_json(record, target)
        done += 1
        print(f"{target}: lengths {ev['episode_lengths']}, q1_mean {q:.1f}", flush=True)
    print(f"wrote {done} {NAME} files into {dst}")
    return 0


if __name__ == "__main__":
    args = sys.argv[1:]
    sys.exit(main(Path(args[0] if args else "outputs/reproduction2"), *(Path(a) for a in args[1:2])))
