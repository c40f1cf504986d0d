"""Where a run's numbers came from: the code (git commit, dirty or not), the command line, the package
versions, the device and host, and when it ran (summary.json's `provenance`, docs/OUTPUTS.md)."""

from __future__ import annotations

import datetime
import platform
import socket
import subprocess
import sys
from functools import cache
from importlib import metadata
from pathlib import Path

import torch

from plas.utils import mask_secrets

PACKAGES = ("plas", "torch", "numpy", "gymnasium", "mujoco", "hydra-core", "omegaconf", "optuna", "h5py")
SOURCE_DIR = Path(__file__).resolve().parents[2]  # the checkout plas runs from (for an editable install)


def now() -> str:
    """The time as ISO 8601 with its UTC offset."""
    return datetime.datetime.now(datetime.UTC).astimezone().isoformat(timespec="seconds")


def _git(*args: str) -> str | None:
    try:
        # --no-optional-locks: `git status` would otherwise refresh the checkout's index, writing
        # .git/index.lock,
        # which a run killed (or out of disk) meanwhile leaves behind, blocking the user's next git command
        out = subprocess.run(["git", "--no-optional-locks", "-C", str(SOURCE_DIR), *args],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@cache
def code_version() -> dict:
    """The git commit of the code and whether the tracked files differ from it (null both when plas is not
    run from a git checkout, e.g. installed from a wheel)."""
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return {"git_commit": None, "git_dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": commit, "git_dirty": None if status is None else bool(status)}


@cache
def package_versions() -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return f"{device} ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def provenance(device: torch.device, started_at: str) -> dict:
    """The record of one run (its end time is set when the summary is written)."""
    # (a storage URL on the command line may hold a password: it is masked, as everywhere plas writes)
    command = [mask_secrets(a) for a in [Path(sys.argv[0]).name, *sys.argv[1:]]]
    return {**code_version(), "command": command,
            "python": platform.python_version(), "packages": package_versions(),
            "device": device_name(device),
            "host": socket.gethostname(), "started_at": started_at, "ended_at": None}
