"""Shared plumbing: seeding, device choice and subnormal floats (torch), and, re-exported from plas.common
(which needs no torch), atomic file writes, locks, storage errors in one line, masking secrets in what is
written."""

from __future__ import annotations

import ctypes
import random
from pathlib import Path

import numpy as np
import torch

from plas.common import (
    MASK,
    STORAGE_ERRNOS,
    Busy,
    LockTimeout,
    atomic_write_bytes,
    atomic_write_json,
    current_umask,
    exclusive_lock,
    file_lock,
    first_line,
    is_locked,
    mask_secrets,
    remove_stale_tmp,
    resolve_path,
    storage_problem,
    unwritable,
)

__all__ = [  # the names other modules import from here (those of plas.common included)
    "MASK", "STORAGE_ERRNOS", "Busy", "LockTimeout", "atomic_write_bytes", "atomic_write_json",
    "current_umask", "exclusive_lock", "file_lock", "first_line", "is_locked", "mask_secrets",
    "remove_stale_tmp", "resolve_path", "storage_problem", "unwritable", "flush_denormals",
    "resolve_device", "set_seed",
]


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"setting 'device' is {name!r} but CUDA is not available here (use device=auto or "
                         "cpu)")
    return torch.device(name)


def _denormals_flushed_everywhere() -> bool:
    """Probe: a parallel op over subnormal inputs gives all zeros only if every thread of torch's pool reads
    subnormals as zero (DAZ)."""
    n = max(1 << 18, 65536 * torch.get_num_threads())
    # The smallest subnormal float32, made from its bit pattern: a float constant would itself be flushed to 0
    # on a thread in FTZ mode. Compared as integers, since a DAZ thread also compares subnormals equal to 0.
    x = torch.ones(n, dtype=torch.int32).view(torch.float32)
    return not bool((x * 2.0).view(torch.int32).any())


def _on_every_pool_thread(fn) -> bool:
    """Run fn() once on each thread of the OpenMP pool that torch (and MKL) use, via GOMP_parallel (GNU
    libgomp's entry point, which LLVM's libomp and Intel's libiomp5 also provide). False where that is not
    possible (no /proc/self/maps, no OpenMP runtime loaded)."""
    names = ("libgomp", "libiomp5", "libomp")
    try:
        with open("/proc/self/maps") as maps:
            lib = next(path for path in (line.split()[-1] for line in maps if "/" in line)
                       if any(Path(path).name.startswith(n + ".so") for n in names))
        gomp = ctypes.CDLL(lib)
        gomp.GOMP_parallel  # noqa: B018 - raises AttributeError where the runtime lacks it
    except (OSError, StopIteration, AttributeError):
        return False
    callback = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(lambda _data: fn())
    gomp.GOMP_parallel.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
    gomp.GOMP_parallel(ctypes.cast(callback, ctypes.c_void_p), None, torch.get_num_threads(), 0)
    return True


def flush_denormals(on: bool = True) -> bool:
    """Flush-to-zero / denormals-are-zero (FTZ/DAZ) for torch's CPU kernels, on every thread of its pool.

    Why: Adam's moment estimates of weights whose gradient is (nearly) always zero, such as those of ReLU
    units that never fire, decay geometrically (x 0.9 and x 0.999 per step) through the subnormal range (below
    1.2e-38), and x86 cores take a microcode assist on every vector instruction that meets one. Measured in a
    paper-size run on synthetic data: after 4,000 steps 27% of the critic's Adam states were subnormal, and
    without FTZ/DAZ the CVAE phase slowed steadily to 1.5-1.7x the time per step by step 20,000, the policy
    phase to 1.1-1.2x (`python -m plas.bench --sections denormals`, BENCHMARKS.md). Such values are below any
    precision these updates carry: a moment of 1e-38 moves a weight by ~1e-34 (eps is 1e-8).

    `torch.set_flush_denormal` sets the mode of the calling thread only; threads created later inherit it, but
    the OpenMP pool may already exist, so this also sets it on each pool thread. Returns whether every thread
    reads subnormals as zero afterwards (False on CPUs without the mode or when the pool cannot be reached).
    """
    if not torch.set_flush_denormal(on):
        return False
    if on and _denormals_flushed_everywhere():
        return True
    _on_every_pool_thread(lambda: torch.set_flush_denormal(on))
    return _denormals_flushed_everywhere() if on else True
