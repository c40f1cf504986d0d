"""A/B of two versions of plas/algorithm.py in one process: the same trainers built from each, measured in
alternating repeats (so a noisy machine slows both alike). Used for BENCHMARKS.md's "what changed" numbers.

    git show <old-commit>:plas/algorithm.py > /tmp/old_algorithm.py
    python docs/benchmarks/ab_algorithm.py /tmp/old_algorithm.py [fp32|bf16] [repeats]
"""

import importlib.util
import statistics
import sys
import time

import plas.algorithm as new
import torch

from plas import bench

spec = importlib.util.spec_from_file_location("old_algorithm", sys.argv[1])
old = importlib.util.module_from_spec(spec)
spec.loader.exec_module(old)
precision = sys.argv[2] if len(sys.argv) > 2 else "fp32"
repeats = int(sys.argv[3]) if len(sys.argv) > 3 else 5
buffer = bench.synthetic_buffer(torch.device("cpu"))


def trainers(m):
    torch.manual_seed(0)
    cvae = m.CVAETrainer(m.CVAE(11, 3, 6, (750, 750), 1.0), 1e-4, 0.5, precision=precision)
    policy = m.PolicyTrainer(m.CVAE(11, 3, 6, (750, 750), 1.0), 11, 3, hidden=(400, 300),
                             perturbation_hidden=(400, 300), max_latent_action=2.0, epsilon=0.0, actor_lr=1e-4,
                             critic_lr=1e-3, discount=0.99, tau=0.005, lmbda=1.0, precision=precision)
    return {"cvae": cvae, "policy": policy}


def rate(trainer, n=150):
    start = time.perf_counter()
    for _ in range(n):
        trainer.update(buffer.sample(100))
    return n / (time.perf_counter() - start)


versions = {"old": trainers(old), "new": trainers(new)}
for v in versions.values():
    for t in v.values():
        rate(t, 30)
rates = {(ver, ph): [] for ver in versions for ph in ("cvae", "policy")}
for _ in range(repeats):
    for (ver, ph), rs in rates.items():
        rs.append(rate(versions[ver][ph]))
for ph in ("cvae", "policy"):
    o, n = rates[("old", ph)], rates[("new", ph)]
    print(f"{ph} {precision}: old {statistics.median(o):.1f} new {statistics.median(n):.1f} steps/s, "
          f"new/old {statistics.median(b / a for a, b in zip(o, n, strict=True)):.3f}")
