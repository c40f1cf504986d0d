"""docs/reproduction/run_study.sh at debug sizes on files made by the test: its parts run as plas-batched
processes two at a time, write ordinary run directories with the rule's CVAE width, a second start trains
nothing (plas-batched's resume of an interrupted part: tests/test_faults_interrupt.py,
tests/test_perf_batched.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import write_d4rl_file

SCRIPT = Path(__file__).resolve().parent.parent / "docs" / "reproduction" / "run_study.sh"
DEBUG = ("cvae.steps=20 policy.steps=20 eval.every=10 eval.episodes=1 eval.last_k=1 checkpoint.every=10 "
         "policy.hidden=[32,32] perturbation.hidden=[32,32] cvae.batch_size=32 policy.batch_size=32")


def study(tmp_path: Path, *parts: str, **extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, STUDY_OUT=str(tmp_path / "out"), PLAS_DATA_DIR=str(tmp_path / "data"),
               PLAS_CVAE_CACHE=str(tmp_path / "cache"), STUDY_EXTRA=DEBUG, STUDY_SEEDS="0,1",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}", **extra)
    return subprocess.run(["bash", str(SCRIPT), *parts], env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_the_study_script_runs_its_parts_resumably(tmp_path):
    for name in ("hopper-medium-replay", "hopper-medium-small"):
        write_d4rl_file(tmp_path / "data" / f"{name}.hdf5", n=400, episode_len=100)
    proc = study(tmp_path, "figure6-seed0", "table-medium-0.05")
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "out"
    summaries = sorted(out.rglob("summary.json"))
    runs = [json.loads(p.read_text()) for p in summaries if "checkpoints" not in p.parts]
    assert len(runs) == 4 + 2 and {r["status"] for r in runs} == {"completed"}
    assert {tuple(r["cvae_hidden"]) for r in runs} == {(128, 128)}  # 400 rows: the appendix's small CVAE
    assert sorted(r["max_latent_action"] for r in runs if r["dataset"] == "hopper-medium-replay-local") \
        == [0.5, 1.0, 2.0, 3.0]
    assert sorted((r["seed"], r["epsilon"]) for r in runs if r["dataset"] == "hopper-medium-small-local") \
        == [(0, 0.05), (1, 0.05)]
    log = (out / "logs" / "study.log").read_text()
    assert "start figure6-seed0" in log and "end table-medium-0.05 (exit 0)" in log
    mtimes = {p: p.stat().st_mtime_ns for p in summaries}
    again = study(tmp_path, "figure6-seed0", "table-medium-0.05")  # everything is done: nothing trains
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in summaries} == mtimes
    bad = study(tmp_path, "figure9")
    assert bad.returncode != 0 and "end figure9 (exit 2)" in (out / "logs" / "study.log").read_text()
