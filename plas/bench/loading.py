"""The load section: a 2M-transition D4RL-layout file through the runner's own loading, then a few training
steps, in a fresh process (`python -m plas.bench.load_child`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from plas.bench.load_child import PREFIX
from plas.data.d4rl_write import write_d4rl_hdf5
from plas.train.speed import ACTION_DIM, STATE_DIM

TRAIN_STEPS = 200  # CVAE steps, then as many policy steps, after loading


def write_d4rl_file(path: Path, n: int, seed: int = 0) -> None:
    """A D4RL-layout HDF5 file of n Hopper-sized transitions (episodes of 1000 steps ending in time-outs)."""
    rng = np.random.default_rng(seed)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[999::1000] = True
    write_d4rl_hdf5(path, {
        "observations": rng.standard_normal((n, STATE_DIM), dtype=np.float32),
        "next_observations": rng.standard_normal((n, STATE_DIM), dtype=np.float32),
        "actions": rng.uniform(-1, 1, (n, ACTION_DIM)).astype(np.float32),
        "rewards": rng.standard_normal(n, dtype=np.float32),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": timeouts,
    })


def bench_load(args) -> dict:
    """A 2M-transition file through the runner's own loading (RunInputs: read, validate, qlearning
    transitions, fingerprint) into the TensorBuffer, then 200 CVAE + 200 policy steps at paper sizes, in a
    fresh process; its peak resident memory (ru_maxrss) is the training process's."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hopper-2m.hdf5"
        write_d4rl_file(path, args.load_transitions)
        size_mb = path.stat().st_size / 2**20
        cmd = [sys.executable, "-m", "plas.bench.load_child", str(path), str(TRAIN_STEPS), repr(time.time())]
        out = subprocess.run(cmd, capture_output=True, text=True,
                             env={**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())})
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith(PREFIX)]
        if out.returncode != 0 or not lines:
            raise RuntimeError(f"load benchmark failed: {out.stderr.strip().splitlines()[-1:]}")
        return {**json.loads(lines[0][len(PREFIX):]), "file_mb": size_mb}


def print_load(r: dict) -> None:
    print(f"\n== data: {r['transitions']} transitions ({r['file_mb']:.0f} MB HDF5)")
    print(f"load (read + validate + transitions + fingerprint + buffer): {r['load_s']:.2f} s")
    print(f"peak RSS after loading {r['rss_after_load_mb']:.0f} MB; after {TRAIN_STEPS} CVAE + {TRAIN_STEPS} "
          f"policy steps {r['peak_rss_mb']:.0f} MB")
