"""Helpers of the fault tests (issue 14, classes 6-7): the real `plas` command started as a subprocess on a
tiny dataset, waited for at a given training step, signalled, killed, starved of disk space or given a
read-only directory; and small file systems (tmpfs) where the test may mount them."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from conftest import PLAS, write_d4rl_file

# Steps enough that a signal sent when a row is logged arrives long before the phase ends (a step takes about
# a millisecond on an idle machine), few enough that a run takes a few seconds.
STEPS = [
    "experiment=debug",
    "dataset=hopper-medium",
    "dataset.env_id=null",
    "cvae.steps=600",
    "policy.steps=600",
    "log.every=10",
    "checkpoint.every=200",
]


def fault_env(plas_env: dict) -> dict:
    env = dict(plas_env)
    env["OMP_NUM_THREADS"] = "1"  # the tiny networks run fastest on one thread (and the machine is shared)
    return env


_SESSION: dict = {}  # the data and the reference run, made once per test session


def fault_data(tmp_path_factory) -> Path:
    """The tiny dataset every fault test trains on."""
    if "data" not in _SESSION:
        _SESSION["data"] = write_d4rl_file(tmp_path_factory.mktemp("data") / "hopper_tiny.hdf5", n=300)
    return _SESSION["data"]


def reference_run(tmp_path_factory) -> Path:
    """An uninterrupted run of STEPS on fault_data (ROOT/run, its CVAE in ROOT/cache), made with umask 002."""
    if "reference" not in _SESSION:
        root = tmp_path_factory.mktemp("reference")
        env = fault_env({**os.environ, "PLAS_CVAE_CACHE": str(root / "cache"),
                         "PLAS_DATA_DIR": str(root / "datasets"), "PYTHONUNBUFFERED": "1"})
        job = run(
            [*STEPS, f"dataset.path={fault_data(tmp_path_factory)}", f"hydra.run.dir={root / 'run'}"],
            env,
            root / "out",
            preexec_fn=lambda: os.umask(0o002),
        )
        assert job.proc.returncode == 0, job.stderr[-3000:]
        _SESSION["reference"] = root
    return _SESSION["reference"]


class Job:
    """A `plas`-like command running in the background, its output in files."""

    def __init__(
        self,
        args: list[str],
        env: dict,
        out: Path,
        preexec_fn=None,
        program: list[str] | None = None,
        cwd: Path | None = None,
    ):
        out.mkdir(parents=True, exist_ok=True)
        self.stdout_path, self.stderr_path = out / "stdout.txt", out / "stderr.txt"
        with open(self.stdout_path, "w") as o, open(self.stderr_path, "w") as e:
            self.proc = subprocess.Popen(
                (PLAS if program is None else program) + list(args),
                env=env,
                stdout=o,
                stderr=e,
                preexec_fn=preexec_fn,
                cwd=cwd,
            )

    @property
    def stdout(self) -> str:
        return self.stdout_path.read_text()

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()

    def wait(self, timeout: float = 600) -> int:
        return self.proc.wait(timeout=timeout)

    def wait_for(self, test, what: str, timeout: float = 600) -> None:
        """Poll until test() holds; fail if the job ended first."""
        deadline = time.monotonic() + timeout
        while not test():
            if self.proc.poll() is not None:
                raise AssertionError(f"the job ended ({self.proc.returncode}) before {what}:\n"
                                     f"{self.stdout[-2000:]}\n{self.stderr[-2000:]}")
            if time.monotonic() > deadline:
                self.proc.kill()
                raise AssertionError(f"timed out waiting for {what}")
            time.sleep(0.01)

    def wait_for_step(self, run_dir: Path, phase: str, step: int) -> None:
        self.wait_for(
            lambda: any(r["phase"] == phase and r["step"] >= step for r in log_rows(run_dir, strict=False)),
            f"{phase} step {step}",
        )

    def kill(self, sig: int) -> int:
        self.proc.send_signal(sig)
        return self.wait()


def run(args: list[str], env: dict, out: Path, **kw) -> Job:
    job = Job(args, env, out, **kw)
    job.wait()
    return job


def log_rows(run_dir: Path, strict: bool = True) -> list[dict]:
    path = Path(run_dir) / "train_log.jsonl"
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            if strict:
                raise
    return rows


def summary(run_dir: Path) -> dict:
    return json.loads((Path(run_dir) / "summary.json").read_text())


def resume_command(stderr: str) -> list[str]:
    """The command the interrupted run's last line says resumes it (`python` made this interpreter)."""
    line = stderr.strip().splitlines()[-1]
    assert "; to resume, run the same command: " in line, stderr[-2000:]
    words = shlex.split(line.split("; to resume, run the same command: ", 1)[1])
    return [sys.executable, *words[1:]] if words[0] == "python" else words


def assert_same_run(run_dir: Path, reference: Path) -> None:
    """Every (phase, step) of the log once, and the log and the final policy equal an uninterrupted run's."""
    rows = log_rows(run_dir)
    keys = [(r["phase"], r["step"]) for r in rows]
    assert len(keys) == len(set(keys)), f"duplicated rows: {sorted(k for k in keys if keys.count(k) > 1)[:6]}"
    assert rows == log_rows(reference)
    mine = torch.load(Path(run_dir) / "checkpoints" / "final_policy.pt")
    theirs = torch.load(Path(reference) / "checkpoints" / "final_policy.pt")
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    assert summary(run_dir)["status"] == "completed"


def assert_no_traceback(job: Job) -> None:
    assert "Traceback" not in job.stdout + job.stderr, job.stderr[-3000:]


def error_line(job: Job) -> str:
    """The one `plas: error:` line a failed job ends with."""
    errors = [line for line in job.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, job.stderr[-3000:]
    assert job.stderr.strip().splitlines()[-1] == errors[0]
    return errors[0]


def can_mount() -> bool:
    """Root may mount small tmpfs folders, but only with PLAS_TEST_MOUNTS=1: in the CI run of 2026-12-15 the
    checkout's files went missing while the suite ran (not explained yet), so the default run stays off
    them."""
    return (os.environ.get("PLAS_TEST_MOUNTS") == "1" and os.geteuid() == 0
            and subprocess.run(["mount", "--version"], capture_output=True).returncode == 0)


@contextmanager
def tmpfs(path: Path, size: str, options: str = "rw"):
    """A tmpfs of `size` at `path` (root only; unmounted after)."""
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"{options},size={size}", "tmpfs", str(path)],
                          capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


@contextmanager
def read_only_dir(path: Path):
    """A directory this process cannot write into: mode 0o555 for a normal user; for root (who writes anywhere
    else) a read-only tmpfs where can_mount(), otherwise the test is skipped."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)
        return
    if not can_mount():
        pytest.skip("root ignores permission bits; a read-only tmpfs needs PLAS_TEST_MOUNTS=1")
    with tmpfs(path, "64k", options="ro"):
        yield path


def remount(path: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(path)], check=True, capture_output=True)
