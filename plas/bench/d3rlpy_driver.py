"""d3rlpy's side of the benchmark, run by d3rlpy's own interpreter by path (it does not import plas):

    ~/.cache/plas/d3rlpy-2.8.1-venv/bin/python plas/bench/d3rlpy_driver.py '{"threads": 1, ...}'

Builds d3rlpy's PLAS / PLASWithPerturbation at the sizes it is given on synthetic data of the benchmark's
shape, then serves "run PHASE N" requests on stdin (one reply line each, prefixed "D3RLPY ") so that its
repeats interleave with the benchmark's. It times `algo.update(batch)` on pre-sampled batches, cycled
(d3rlpy's own per-transition sampling is left out, which favours d3rlpy).
"""

import json
import sys
import time

import d3rlpy
import numpy as np
import torch
from d3rlpy.algos import PLASConfig, PLASWithPerturbationConfig
from d3rlpy.dataset import MDPDataset
from d3rlpy.models.encoders import VectorEncoderFactory

PREFIX = "D3RLPY "  # d3rlpy logs to stdout too: the replies carry a prefix


def reply(obj: dict) -> None:
    print(PREFIX + json.dumps(obj), flush=True)


def build(a: dict) -> dict:
    """phase -> (algo, pre-sampled batches)."""
    d3rlpy.seed(0)
    rng = np.random.default_rng(0)
    n, sd, ad = a["n"], a["state_dim"], a["action_dim"]
    timeouts = np.zeros(n, dtype=np.float32)
    timeouts[999::1000] = 1.0
    ds = MDPDataset(rng.standard_normal((n, sd)).astype(np.float32),
                    (rng.random((n, ad)) * 2 - 1).astype(np.float32),
                    rng.standard_normal(n).astype(np.float32), np.zeros(n, dtype=np.float32),
                    timeouts=timeouts)
    algos = {}
    for name, cls, warmup in (("cvae", PLASConfig, 10**9), ("policy", PLASConfig, 0),
                              ("policy_perturbation", PLASWithPerturbationConfig, 0)):
        algo = cls(batch_size=a["batch_size"], warmup_steps=warmup,
                   actor_encoder_factory=VectorEncoderFactory(a["hidden"]),
                   critic_encoder_factory=VectorEncoderFactory(a["hidden"]),
                   imitator_encoder_factory=VectorEncoderFactory(a["cvae_hidden"])).create(device="cpu:0")
        algo.build_with_dataset(ds)
        algos[name] = (algo, [ds.sample_transition_batch(a["batch_size"]) for _ in range(a["n_batches"])])
    return algos


def main() -> None:
    a = json.loads(sys.argv[1])
    if a["flush_denormals"]:
        torch.set_flush_denormal(True)  # before torch's thread pool exists, so its threads inherit the mode
    torch.set_num_threads(a["threads"])
    clock = time.process_time if a["clock"] == "cpu" else time.perf_counter
    algos = build(a)
    reply({"ready": True, "d3rlpy": d3rlpy.__version__, "torch": torch.__version__,
           "threads": torch.get_num_threads()})
    for line in sys.stdin:
        _, name, steps = line.split()
        algo, batches = algos[name]
        t = clock()
        for i in range(int(steps)):
            algo.update(batches[i % len(batches)])
        reply({"rate": int(steps) / (clock() - t)})


if __name__ == "__main__":
    main()
