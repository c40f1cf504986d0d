"""The batched section: K policies on one shared CVAE trained as one stacked model (`BatchedPolicyTrainer`)
against the same K trained one after another."""

from __future__ import annotations

import statistics

import torch

from plas.algo.fast.batched import BatchedPolicyTrainer
from plas.bench.trainers import new_cvae, policy_trainer
from plas.config import CVAEConfig
from plas.train.speed import CLOCK, round_robin

MAX_LATENT_ACTIONS = (0.5, 1.0, 2.0, 3.0)  # Figure 6's members


def bench_batched(args, device, buffer) -> dict:
    """K = 4 policies (Figure 6: max latent action 0.5, 1, 2, 3) on one shared CVAE: batched vs one after
    another; the rate is summed policy steps/s (K * steps / time)."""
    k, bs, clock = len(MAX_LATENT_ACTIONS), args.batch_size, CLOCK[args.clock]
    torch.manual_seed(0)
    cvae = new_cvae(device, CVAEConfig())
    seq = [policy_trainer(device, cvae, max_latent_action=m) for m in MAX_LATENT_ACTIONS]
    batched = BatchedPolicyTrainer([policy_trainer(device, cvae, max_latent_action=m)
                                    for m in MAX_LATENT_ACTIONS])
    gens = [torch.Generator(device=device).manual_seed(i) for i in range(k)]

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    def sequential(n: int) -> float:
        start = clock()
        for t in seq:
            for _ in range(n):
                t.update(buffer.sample(bs))
        sync()
        return k * n / (clock() - start)

    def together(n: int) -> float:
        start = clock()
        for _ in range(n):
            batched.update(buffer.sample_members(gens, bs))
        sync()
        return k * n / (clock() - start)

    steps = max(20, args.steps // 2)
    rates = round_robin({"sequential": sequential, "batched": together}, steps, args.repeats, warmup=10)
    return {name: (statistics.median(r), r) for name, r in rates.items()}


def print_batched(b: dict) -> float:
    """Prints the section; returns the median of the per-repeat batched / sequential ratios."""
    ratio = statistics.median(x / y for x, y in zip(b["batched"][1], b["sequential"][1], strict=True))
    print("\n== batched policies: 4 members (max latent action 0.5, 1, 2, 3) on one CVAE, "
          "summed policy steps/s")
    for name, (rate, _) in b.items():
        print(f"{name:<22}{rate:>9.1f}")
    print(f"batched / sequential (median of per-repeat ratios): {ratio:.2f}")
    return ratio
