"""Whole training steps as CUDA graphs (`cvae.cuda_graph`, `policy.cuda_graph`): captured once, replayed.

Why: on a GPU a paper-size step is bound by kernel launches, not arithmetic (a policy step is a few hundred
small kernels, each costing microseconds of Python, dispatch and driver time); a replayed graph launches them
all at once.

What is captured is the whole step the training loop calls, batch draw included: the index draw
(`torch.randint` with the buffer's own device generator, registered with the graph, so that each replay draws
the next indices exactly as an eager step would), the gather into the batch, forward and backward, the Adam
update and the target averaging. The batch tensors are allocated inside the capture, in the graph's private
memory pool, so they are the graph's static batch buffers; the dataset table, the parameters, gradient buffers
and optimiser states are tensors that live across steps and are never reallocated. The Adam update is the fast
path's `AdamStep` (`_foreach_add_` on the step counters, then `_fused_adam_`): fused Adam keeps its step
counters on the device and both kernels read only device tensors, so the kernels can be captured as they are
(`torch.optim.Adam.step` itself would refuse a capture without `capturable=True`, but it is not what runs).

Following PyTorch's CUDA graphs notes: the first `warmup` steps run eagerly on a side stream (they create the
optimiser states, cuBLAS workspaces and allocator pools the capture needs; they are real training steps), the
next call captures the step on that same stream, then replays it to perform it, and every later call replays.
The default CUDA generator (the CVAE's reparameterisation noise) is registered by torch itself.

Caveats: the returned tensors are the graph's outputs, overwritten by the next step (read them before calling
again, as the training loop does); the learning rate is a constant of the capture; parameters, gradient
buffers and optimiser states must stay the same tensors (load state before the first step, never after).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import torch

T = TypeVar("T")
WARMUP_STEPS = 3  # eager steps before the capture (PyTorch's CUDA graph notes use 3)


def graphs_supported() -> bool:
    """CUDA here, and a torch that can register a user generator with a graph (2.4 and later): without that,
    a captured `randint(generator=...)` would be refused."""
    return torch.cuda.is_available() and hasattr(torch.cuda.CUDAGraph, "register_generator_state")


class GraphedStep(Generic[T]):
    """`step()` captured in a CUDA graph of the current CUDA device after `warmup` eager calls; `generators`
    are the device generators the step draws from besides the default one (the buffer's); `setting` is named
    when the capture fails."""

    def __init__(self, step: Callable[[], T], generators: Sequence[torch.Generator] = (),
                 warmup: int = WARMUP_STEPS, setting: str = "cuda_graph"):
        if warmup < 1:
            raise ValueError("a CUDA graph needs at least one eager warm-up step before its capture")
        self.step, self.generators, self.warmup, self.setting = step, list(generators), warmup, setting
        self.calls = 0
        self.graph = None
        self.out: T | None = None
        self._side = torch.cuda.Stream()

    def __call__(self) -> T:
        self.calls += 1
        if self.graph is not None:
            self.graph.replay()
            return self.out
        if self.calls <= self.warmup:
            self._side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(self._side):
                out = self.step()
            torch.cuda.current_stream().wait_stream(self._side)
            return out
        self._capture()
        self.graph.replay()  # the capture only records: this call's step runs here
        return self.out

    def _capture(self) -> None:
        graph = torch.cuda.CUDAGraph()
        for g in self.generators:
            graph.register_generator_state(g)
        try:
            # on the warm-up's stream: the cuBLAS workspace and allocator state made there are the capture's
            with torch.cuda.graph(graph, stream=self._side):
                out = self.step()
        except RuntimeError as e:
            raise RuntimeError(f"CUDA graph capture of the training step failed ({e}); "
                               f"run with {self.setting}=false") from e
        self.graph, self.out = graph, out
