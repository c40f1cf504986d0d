"""Benchmark: PLAS training, batched training, evaluation and data loading at the paper's sizes, this project
side by side with d3rlpy 2.8.1 and a plain loop in the original code's style, as ratios from one run.

    python -m plas.bench [--steps 200] [--repeats 5] [--threads N] [--d3rlpy-python PATH | --no-d3rlpy]
                         [--sections train,bounds,denormals,batched,eval,load] [--clock wall|cpu]
    python -m plas.bench --suite gpu --json gpu.json     # one CUDA device, under 8 minutes (plas.bench.gpu)
    python -m plas.bench --suite cli [--vs-tree OLD]     # the commands' start (plas.bench.cli_start)

Training rates are gradient steps/s on synthetic Hopper-sized data (11-dim states, 3-dim actions, batch 100,
the default (paper) network sizes of plas.config), medians over repeats. The candidates are measured
round-robin (repeat r of every candidate before repeat r + 1 of any), d3rlpy in a subprocess of its own
virtual environment that waits for each of its turns, so a busy shared machine slows them all alike.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
from pathlib import Path

import torch

from plas.bench.batched import bench_batched, print_batched
from plas.bench.cli_start import bench_cli, print_cli
from plas.bench.d3rlpy_client import D3RLPY_VENV, d3rlpy_for
from plas.bench.evaluation import bench_eval, print_eval
from plas.bench.gpu import BUDGET_S, run_suite
from plas.bench.loading import bench_load, print_load
from plas.bench.trainers import paper_sizes
from plas.bench.training import (
    bench_bounds,
    bench_denormals,
    bench_long,
    bench_train,
    print_bounds,
    print_stretches,
    print_train,
)
from plas.train.speed import CLOCK, synthetic_buffer
from plas.utils import flush_denormals

SECTIONS = "train,bounds,denormals,batched,eval,load"  # the default; `long` is opt-in


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="plas-bench", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="steps per repeat and candidate")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=100)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, = cores)")
    parser.add_argument("--suite", choices=("cpu", "gpu", "cli"), default="cpu",
                        help="cpu: the sections below (default); gpu: the prepared CUDA measurement "
                             "(plas.bench.gpu); cli: the commands' start, --help and refusals "
                             "(plas.bench.cli_start; --repeats)")
    parser.add_argument("--vs-tree", default=None, metavar="DIR",
                        help="cli suite: also time another checkout of plas (PYTHONPATH=DIR), pair by pair")
    parser.add_argument("--device", default=None, help="default: cpu (cpu suite), cuda (gpu suite)")
    parser.add_argument("--budget-s", type=float, default=BUDGET_S,
                        help=f"gpu suite: seconds for the whole suite, tests included "
                             f"(default {BUDGET_S:.0f})")
    # gpu suite's logic on tiny sizes
    parser.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--d3rlpy-python", default=None,
                        help=f"interpreter with d3rlpy 2.8.1 (default: {D3RLPY_VENV}/bin/python, "
                             "made if missing)")
    parser.add_argument("--no-d3rlpy", action="store_true")
    parser.add_argument("--no-flush-denormals", action="store_true",
                        help="leave subnormal floats on (this project flushes them by default: "
                             "flush_denormals)")
    parser.add_argument("--d3rlpy-flush-denormals", action="store_true",
                        help="give d3rlpy FTZ/DAZ too (it does not set it itself)")
    parser.add_argument("--sections", default=SECTIONS, help=f"comma-separated, of {SECTIONS},long")
    parser.add_argument("--load-transitions", type=int, default=2_000_000)
    parser.add_argument("--long-steps", type=int, default=20000,
                        help="steps per phase and candidate in the long section (a multiple of 1000)")
    parser.add_argument("--denormal-steps", type=int, default=4000,
                        help="steps per trainer in the denormals section "
                             "(a multiple of 1000; less for a smoke test)")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    parser.add_argument("--clock", choices=sorted(CLOCK), default="wall",
                        help="wall time, or the process's CPU time "
                             "(only with --threads 1; training sections)")
    args = parser.parse_args(argv)
    if args.suite == "gpu":
        args.device = args.device or "cuda"
        if not args.tiny and not (args.device.startswith("cuda") and torch.cuda.is_available()):
            print(f"plas-bench: error: --suite gpu measures a CUDA device, and torch {torch.__version__} "
                  f"sees none (torch.cuda.is_available() is {torch.cuda.is_available()}; "
                  f"device {args.device})",
                  file=sys.stderr)
            sys.exit(2)
    args.device = args.device or "cpu"
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.clock == "cpu" and torch.get_num_threads() != 1:
        parser.error("--clock cpu needs --threads 1 (with more threads CPU time is not time per step)")
    return args


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        model = "unknown CPU"
    return f"{model}, {os.cpu_count()} logical CPUs, load average {os.getloadavg()[0]:.2f} at start"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.suite == "gpu":
        run_suite(args)
        return
    if args.suite == "cli":
        rows = bench_cli(args.repeats, args.vs_tree)
        print_cli(rows, args.vs_tree)
        if args.json:
            Path(args.json).write_text(json.dumps({"machine": machine(), "cli": rows}, indent=1))
        return
    flushed = False if args.no_flush_denormals else flush_denormals(True)
    sections = set(args.sections.split(","))
    device = torch.device(args.device)
    print(f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, "
          f"batch {args.batch_size}, "
          f"{paper_sizes()}; {machine()}; {args.clock} clock; subnormals flushed: "
          f"plas {flushed}, d3rlpy {args.d3rlpy_flush_denormals}", flush=True)
    results: dict = {"torch": torch.__version__, "threads": torch.get_num_threads(), "machine": machine(),
                     "clock": args.clock, "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                     "flush_denormals": flushed, "d3rlpy_flush_denormals": args.d3rlpy_flush_denormals}
    buffer = synthetic_buffer(device)
    if "train" in sections:
        with d3rlpy_for(args, device) as d3:
            if d3 is not None:
                results["d3rlpy"] = d3.info
            rows = bench_train(args, device, buffer, d3)
        print_train(args, rows)
        results["train"] = [{"phase": ph, "candidate": nm, "median": r, "rates": rs}
                            for ph, nm, r, rs in rows]
    if "bounds" in sections:
        rows = bench_bounds(args, device, buffer)
        print_bounds(args, rows)
        results["bounds"] = rows
    if "long" in sections:
        # fresh batches for a long run: 1,000 pre-sampled ones, cycled (d3rlpy's own sampling left out)
        with d3rlpy_for(args, device, n_batches=1000) as d3:
            lg = bench_long(args, device, buffer, d3)
        print(f"\n== along a run: steps/s per {min(1000, args.long_steps)} steps over the first "
              f"{args.long_steps} steps of each phase (alternating chunks of 500)")
        print_stretches(lg, 14)
        results["long"] = lg
    if "denormals" in sections:
        dn = bench_denormals(args, device, buffer)
        print(f"\n== subnormal floats: steps/s per {min(1000, args.denormal_steps)} steps along the first "
              f"{args.denormal_steps} steps of a run, flushed (FTZ/DAZ) vs not")
        print_stretches(dn, 13)
        results["denormals"] = dn
    if "batched" in sections:
        b = bench_batched(args, device, buffer)
        ratio = print_batched(b)
        results["batched"] = {name: {"median": r, "rates": rs}
                              for name, (r, rs) in b.items()} | {"ratio": ratio}
    if "eval" in sections:
        e = bench_eval(args, device)
        ratio = print_eval(e)
        results["eval"] = {name: {"median_s": s, "times": ts}
                           for name, (s, ts) in e.items()} | {"speedup": ratio}
    if "load" in sections:
        r = bench_load(args)
        print_load(r)
        results["load"] = r
    results["self_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
