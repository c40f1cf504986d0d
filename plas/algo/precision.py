"""The precision modes of a training step (`cvae.precision`, `policy.precision`) as contexts around the step.

`fp32` is plain float32; `tf32` runs the float32 matmuls on CUDA in TensorFloat-32 (10-bit mantissa inputs,
float32 accumulation; CPU matmuls never use TF32); `bf16` runs the readable updates under torch's autocast
(bfloat16 matmuls, float32 weights, losses and optimiser states). The fast paths do bf16 their own way
(bfloat16 working copies of the weights, `plas.algo.fast.kernels.WorkingCopy`) and use `matmul_mode` only.
"""

from __future__ import annotations

from contextlib import contextmanager, nullcontext

import torch

PRECISIONS = ("fp32", "bf16", "tf32")


@contextmanager
def _tf32_matmuls():
    # torch keeps this mode process-wide; set for the step only, so trainers of other precisions in the same
    # process (the benchmark, plas-batched's tests) keep theirs. torch >= 2.9 refuses a mix of its old and new
    # switches, so the new one is used where it exists.
    m = torch.backends.cuda.matmul
    new = hasattr(m, "fp32_precision")
    before = m.fp32_precision if new else m.allow_tf32
    if new:
        m.fp32_precision = "tf32"
    else:
        m.allow_tf32 = True
    try:
        yield
    finally:
        if new:
            m.fp32_precision = before
        else:
            m.allow_tf32 = before


def matmul_mode(precision: str):
    """The block's float32 matmuls in TensorFloat-32 for `precision: tf32`; nothing for the others."""
    return _tf32_matmuls() if precision == "tf32" else nullcontext()


def precision_mode(precision: str, device: torch.device):
    """The context a readable update runs in: autocast to bfloat16 for `bf16`, `matmul_mode` otherwise."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return matmul_mode(precision)
