"""The CLI's start: how long the commands take to answer where nothing is trained (`plas --help`, the settings
listing, the refusal of a bad setting or override), each a whole process, timed from outside. With
`--vs-tree DIR` each command also runs from another checkout of plas (PYTHONPATH=DIR), in turn with this one
(A B A B ...), and the ratio is taken pair by pair, so a comparison holds while a shared machine's speed
drifts.

    python -m plas.bench --suite cli [--repeats 7] [--vs-tree ../plas-old] [--json cli.json]

Each command runs as `python -m MODULE ARGS` (the console scripts are this checkout's), in a temporary folder,
with the output discarded; the figures are wall seconds and the process's CPU seconds (user + sys, from the
operating system's accounting of the finished child), medians over the repeats, one warm-up run first.
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# (what it shows, module, arguments, the exit code it must end with)
COMMANDS = [
    ("plas --help", "plas", ["--help"], 0),
    ("python -m plas.config", "plas.config", [], 0),
    ("plas policy.max_latnt_action=1 (did you mean)", "plas", ["policy.max_latnt_action=1"], 2),
    ("plas seed=-1 (out of range)", "plas", ["seed=-1"], 2),
    ("plas network=nope (unknown option)", "plas", ["network=nope"], 2),
    ("plas-batched, a bad shared override", "plas.cli.batched",
     ["--members", "seed=0,1", "--out", "out", "policy.max_latnt_action=1"], 2),
]


def _once(module: str, args: list[str], tree: str | None, cwd: str, code: int) -> tuple[float, float]:
    """(wall, CPU) seconds of one run of the command."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = tree + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != code:
        raise RuntimeError(f"python -m {module} {' '.join(args)} ({tree or 'this tree'}) ended with "
                           f"{proc.returncode}, not {code}: {proc.stderr.strip()[-500:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bench_cli(repeats: int = 7, vs_tree: str | None = None) -> list[dict]:
    """One row per command: this tree's median wall and CPU seconds and, with `vs_tree`, the other tree's and
    the median of the pairwise ratios (other / this)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="plas-cli-bench-") as cwd:
        for what, module, args, code in COMMANDS:
            trees = [None] if vs_tree is None else [None, vs_tree]
            times: dict = {t: [] for t in trees}
            for t in trees:  # the warm-up: the file system's caches, Python's bytecode caches
                _once(module, args, t, cwd, code)
            for _ in range(repeats):
                for t in trees:
                    times[t].append(_once(module, args, t, cwd, code))
            row = {"command": what, "wall_s": statistics.median(w for w, _ in times[None]),
                   "cpu_s": statistics.median(c for _, c in times[None]), "runs": times[None]}
            if vs_tree is not None:
                pairs = zip(times[None], times[vs_tree], strict=True)
                row |= {"other_wall_s": statistics.median(w for w, _ in times[vs_tree]),
                        "other_cpu_s": statistics.median(c for _, c in times[vs_tree]),
                        "other_runs": times[vs_tree],
                        "ratio_wall": statistics.median(o[0] / n[0] for n, o in pairs)}
            rows.append(row)
    return rows


def print_cli(rows: list[dict], vs_tree: str | None) -> None:
    print("\n== CLI start: seconds to answer, whole process (median; CPU = user + sys)")
    head = f"{'command':<48s} {'wall':>7s} {'CPU':>7s}"
    if vs_tree is not None:
        head += f" {'other wall':>11s} {'other CPU':>10s} {'ratio':>7s}   (other = {Path(vs_tree)})"
    print(head)
    for r in rows:
        line = f"{r['command']:<48s} {r['wall_s']:7.2f} {r['cpu_s']:7.2f}"
        if vs_tree is not None:
            line += f" {r['other_wall_s']:11.2f} {r['other_cpu_s']:10.2f} {r['ratio_wall']:6.2f}x"
        print(line, flush=True)
