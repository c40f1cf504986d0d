"""d3rlpy 2.8.1 in its own virtual environment: `d3rlpy_driver.py` run there by path, driven over a pipe so
that its repeats interleave with this project's candidates."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from plas.config import CVAEConfig, PolicyConfig
from plas.train.speed import ACTION_DIM, STATE_DIM, N

# d3rlpy's own venv: $PLAS_D3RLPY_VENV, else in the user's cache folder (never inside the project's venv)
D3RLPY_VENV = Path(os.environ.get("PLAS_D3RLPY_VENV") or Path(
    os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "plas" / "d3rlpy-2.8.1-venv")
DRIVER = Path(__file__).with_name("d3rlpy_driver.py")
PREFIX = "D3RLPY "


def ensure_d3rlpy(python: str | None) -> str:
    """The interpreter of d3rlpy's own venv; created (torch 2.13.0 CPU first, then d3rlpy 2.8.1) if
    missing."""
    if python:
        return python
    exe = D3RLPY_VENV / "bin" / "python"
    if not exe.is_file():
        print(f"[bench] creating d3rlpy's virtual environment in {D3RLPY_VENV}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(D3RLPY_VENV)], check=True)
        pip = [str(exe), "-m", "pip", "install", "-q"]
        subprocess.run(pip + ["torch==2.13.0"], check=True)  # first, so no CUDA build is pulled
        subprocess.run(pip + ["d3rlpy==2.8.1"], check=True)
    return str(exe)


class D3rlpy:
    """The driver process at the paper's sizes; `runner(phase)` is a candidate for `round_robin`."""

    def __init__(self, python: str, threads: int, batch_size: int, clock_name: str = "wall",
                 flush_denormals: bool = False, n_batches: int = 64):
        args = {"threads": threads, "clock": clock_name, "flush_denormals": flush_denormals,
                "n_batches": n_batches, "n": N, "state_dim": STATE_DIM, "action_dim": ACTION_DIM,
                "batch_size": batch_size,
                "hidden": list(PolicyConfig().hidden), "cvae_hidden": list(CVAEConfig().hidden)}
        # -I: the driver's own folder (this package's modules) stays off its sys.path, so nothing here shadows
        # a module d3rlpy or torch imports
        self.proc = subprocess.Popen([python, "-I", str(DRIVER), json.dumps(args)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.info = self._read()

    def _read(self) -> dict:
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"the d3rlpy driver exited early (run {DRIVER} by hand to see why)")
            if line.startswith(PREFIX):
                return json.loads(line[len(PREFIX):])

    def runner(self, phase: str):
        def run(steps: int) -> float:
            self.proc.stdin.write(f"run {phase} {steps}\n")
            self.proc.stdin.flush()
            return self._read()["rate"]
        return run

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)

    def __enter__(self) -> D3rlpy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def d3rlpy_for(args, device: torch.device, n_batches: int = 64):
    """The d3rlpy driver for this benchmark run as a context (closed on exit), or a null context yielding None
    with --no-d3rlpy or off the CPU."""
    if args.no_d3rlpy or device.type != "cpu":
        return contextlib.nullcontext()
    return D3rlpy(ensure_d3rlpy(args.d3rlpy_python), torch.get_num_threads(), args.batch_size, args.clock,
                  args.d3rlpy_flush_denormals, n_batches=n_batches)
