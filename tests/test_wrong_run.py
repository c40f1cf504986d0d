"""A run directory belongs to the run that made it, with the real `plas` command: re-running a completed
directory (the same command, or other settings) leaves its .hydra record untouched, and a second process aimed
at a directory another process is running in is refused by its lock, in one line, writing nothing there."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

from conftest import PLAS, write_d4rl_file

from plas.cli.train import main as train_main
from plas.train.run_dir import LOCK


def record(run_dir: Path) -> dict:
    """Every file of .hydra/ with its bytes and modification time."""
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted((run_dir / ".hydra").iterdir())}


def plas(args: list[str], env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(PLAS + args, env=env, capture_output=True, text=True, timeout=600)


def outputs(plas_env: dict) -> dict:
    return {k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")}


def test_rerunning_a_completed_directory_leaves_its_hydra_record_untouched(tmp_path, plas_env, command):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=300)
    run_dir = tmp_path / "run"
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "dataset.env_id=null", f"hydra.run.dir={run_dir}"]
    first = plas(common, plas_env)
    assert first.returncode == 0, first.stderr[-2000:]
    before = record(run_dir)
    assert set(before) == {"config.yaml", "hydra.yaml", "overrides.yaml"}
    for path in (run_dir / ".hydra").iterdir():  # an hour back, so that a rewrite would show in the times
        os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns - 3600 * 10**9))
    before = record(run_dir)
    # the reruns in-process (plas's main(), as the console script calls it)
    same = command(train_main, *common, "log.every=5", env=outputs(plas_env))  # log.every changes no result
    assert same.code == 0 and "already completed; skipping" in same.out, same.err[-2000:]
    other = command(train_main, *common, "seed=3", env=outputs(plas_env))
    assert other.code == 2 and "[plas] dataset" not in other.out
    [line] = other.err_lines
    assert line.startswith("plas: error: ") and "holds a completed run of other settings" in line
    assert "seed 0 there, 3 here" in line
    assert record(run_dir) == before
    assert json.loads((run_dir / "summary.json").read_text())["seed"] == 0


def test_a_second_process_on_a_running_directory_is_refused_by_the_lock(tmp_path, plas_env, command):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=300)
    run_dir = tmp_path / "run"
    args = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "dataset.env_id=null",
            "policy.steps=1000000", f"hydra.run.dir={run_dir}"]
    first = subprocess.Popen(PLAS + args, env=plas_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while "pid" not in ((run_dir / LOCK).read_text() if (run_dir / LOCK).is_file() else "") and \
                first.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert first.poll() is None, "the first process ended before the test started the second"
        before = record(run_dir)
        # the second in-process: plas's main(), as the console script calls it
        second = command(train_main, *args, env=outputs(plas_env))
        assert first.poll() is None  # the first still runs: the second really met its lock
        assert second.code == 2
        [line] = second.err_lines
        assert line.startswith(f"plas: error: run directory {run_dir} is in use by another plas process (pid "
                               f"{first.pid} on ")
        assert "[plas] dataset" not in second.out  # refused before loading anything
        assert record(run_dir) == before
        # nothing of it in the first's log
        assert "in use by another" not in (run_dir / "console.log").read_text()
    finally:
        first.kill()
        first.wait()
    # the first's, as it left it
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "running"
