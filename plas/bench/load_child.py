"""The load section's training process, run fresh so that its peak resident memory is a training process's:

    python -m plas.bench.load_child FILE STEPS STARTED

loads a D4RL-layout file through the runner's own path (`RunInputs`: read, validate, transitions,
fingerprint) into the `TensorBuffer`, then takes STEPS CVAE and STEPS policy steps with the default (paper)
settings; prints one line "LOAD_RESULT {json}". STARTED is the parent's time.time() at launch, so imports_s is
the interpreter's start and imports.
"""

from __future__ import annotations

import json
import resource
import sys
import time

from plas.algo import make_cvae, make_cvae_trainer, make_policy_trainer
from plas.config import compose
from plas.data.batch import TensorBuffer
from plas.train.prepare import RunInputs

PREFIX = "LOAD_RESULT "


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv: list[str]) -> dict:
    path, steps, started = argv[0], int(argv[1]), float(argv[2])
    t0 = time.perf_counter()
    imports_s = time.time() - started
    cfg = compose(["dataset=hopper-medium", f"dataset.path={path}", "dataset.env_id=null", "eval.episodes=0"])
    t1 = time.perf_counter()
    inputs = RunInputs(cfg)
    d = inputs.data
    buf = TensorBuffer.from_transitions(d, device="cpu", seed=0)
    t2 = time.perf_counter()
    rss_loaded = peak_rss_mb()
    cvae = make_cvae(d.obs_dim, d.action_dim, inputs.max_action, cfg.cvae)
    cvae_trainer = make_cvae_trainer(cvae, cfg.cvae)
    for _ in range(steps):
        cvae_trainer.update(buf.sample(cfg.cvae.batch_size))
    policy_trainer = make_policy_trainer(cvae, d.obs_dim, d.action_dim, cfg.policy, cfg.perturbation)
    for _ in range(steps):
        policy_trainer.update(buf.sample(cfg.policy.batch_size))
    return {"load_s": t2 - t1, "imports_s": imports_s, "compose_s": t1 - t0, "transitions": len(buf),
            "rss_after_load_mb": rss_loaded, "peak_rss_mb": peak_rss_mb()}


if __name__ == "__main__":
    print(PREFIX + json.dumps(main(sys.argv[1:])), flush=True)
