"""Training speed on synthetic Hopper-sized data: the timing helpers `plas-sweep cost` prices sweeps with and
the benchmark (`python -m plas.bench`) measures with."""

from __future__ import annotations

import time

import torch

from plas.data.batch import TensorBuffer

STATE_DIM, ACTION_DIM, N = 11, 3, 200_000

# Wall-clock time by default. `--clock cpu` (with --threads 1) times the process's CPU time instead: on a
# shared machine it leaves out the time the one thread waits for a core, so the rates measure the code.
CLOCK = {"wall": time.perf_counter, "cpu": time.process_time}


def synthetic_buffer(device: torch.device, seed: int = 0) -> TensorBuffer:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N, STATE_DIM, generator=g)
    act = torch.rand(N, ACTION_DIM, generator=g) * 2 - 1
    return TensorBuffer.from_arrays(obs, act, torch.randn(N, generator=g),
                                    torch.randn(N, STATE_DIM, generator=g), torch.zeros(N), device=device,
                                    seed=seed)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(update, buffer: TensorBuffer, batch_size: int, steps: int, clock=time.perf_counter) -> float:
    """Steps/s of `steps` updates on fresh batches."""
    start = clock()
    for _ in range(steps):
        update(buffer.sample(batch_size))
    _sync(buffer.device)
    return steps / (clock() - start)


def round_robin(candidates: dict, steps: int, repeats: int,
                warmup: int | None = None) -> dict[str, list[float]]:
    """candidates: name -> run(n_steps) returning steps/s. Warm-up once, then repeat r of every candidate
    before repeat r + 1 of any."""
    for run in candidates.values():
        run(warmup if warmup is not None else max(10, steps // 10))
    rates: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(repeats):
        for name, run in candidates.items():
            rates[name].append(run(steps))
    return rates
