"""A/B of the benchmark's train section between two commits in one run: each commit's own \
`python -m plas.bench`
(from its own tree: the old one in a git worktree) run in alternation, so that machine load hits both alike.

    git worktree add --detach /work/bench-old c34cb38      # made by the script when missing (--old-commit)
    python docs/benchmarks/ab_commits.py [--old-tree /work/bench-old] [--old-commit c34cb38] [--new-tree .]
                                         [--pairs 5] [--steps 200] [--repeats 1] [--json ab.json]

Each run is `python -m plas.bench --sections train --no-d3rlpy --threads 1 --clock cpu --batch-size 100`
(fp32 and the other candidates at the paper's sizes, one thread, the process's CPU time: robust to other jobs
on a shared machine) with PYTHONPATH and the working directory set to its tree. Pairs alternate their order
(old, new, then new, old, ...). Per candidate both trees report: the median over runs of each run's median
rate, and the median (and range) over pairs of the per-pair ratio new / old. Candidates only one tree has are
listed without a ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

BENCH = ["-m", "plas.bench", "--sections", "train", "--no-d3rlpy", "--threads", "1", "--clock", "cpu",
         "--batch-size", "100"]


def ensure_tree(path: Path, commit: str, repo: Path) -> None:
    """A detached worktree of `commit` at `path` (made when missing; an existing one must be at `commit`)."""
    want = subprocess.run(["git", "-C", str(repo), "rev-parse", commit], capture_output=True, text=True,
                          check=True).stdout.strip()
    if not path.exists():
        subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(path), commit], check=True)
    head = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    if head != want:
        sys.exit(f"{path} is at {head[:12]}, not {commit} ({want[:12]}): pass another --old-tree")


def run_bench(tree: Path, extra: list[str], tmp: Path) -> dict[tuple[str, str], float]:
    """(phase, candidate) -> the run's median steps/s, from `tree`'s own benchmark."""
    out = tmp / "run.json"
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, *BENCH, *extra, "--json", str(out)], cwd=tree, env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"the benchmark in {tree} failed:\n{proc.stderr[-2000:]}")
    return {(r["phase"], r["candidate"]): r["median"] for r in json.loads(out.read_text())["train"]}


def describe(tree: Path) -> str:
    """The tree's commit, with '+changes' when its working tree differs from it."""
    head = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return head + ("+changes" if dirty else "")


def main(argv: list[str] | None = None) -> None:
    here = Path(__file__).resolve().parents[2]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old-tree", type=Path, default=Path("/work/bench-old"))
    p.add_argument("--old-commit", default="c34cb38",
                   help="the commit --old-tree must be at (made when missing)")
    p.add_argument("--new-tree", type=Path, default=here)
    p.add_argument("--pairs", type=int, default=5)
    p.add_argument("--steps", type=int, default=200, help="steps per repeat and candidate, in each run")
    p.add_argument("--repeats", type=int, default=1, help="repeats per run (a run reports their median)")
    p.add_argument("--json", type=Path, default=None,
                   help="also write every run's rates and the summary here")
    args = p.parse_args(argv)
    ensure_tree(args.old_tree, args.old_commit, here)
    trees = {"old": args.old_tree.resolve(), "new": args.new_tree.resolve()}
    extra = ["--steps", str(args.steps), "--repeats", str(args.repeats)]
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            for version in ("old", "new") if i % 2 == 0 else ("new", "old"):
                runs[version].append(run_bench(trees[version], extra, Path(tmp)))
            o, n = runs["old"][-1], runs["new"][-1]
            common = [k for k in n if k in o]
            print(f"pair {i + 1}/{args.pairs}: " + ", ".join(f"{ph} {nm} {n[(ph, nm)] / o[(ph, nm)]:.3f}"
                                                              for ph, nm in common), flush=True)
    keys = list(dict.fromkeys([*runs["old"][0], *runs["new"][0]]))
    summary = []
    names = {v: f"{describe(t)} ({t})" for v, t in trees.items()}
    print(f"\n== train section, old {names['old']} vs new {names['new']}: steps/s, median of "
          f"{args.pairs} runs each ({args.repeats} x {args.steps} steps per run; 1 thread, CPU clock, fp32 "
          "unless named, batch 100)")
    print(f"{'phase':<22}{'candidate':<28}{'old':>8}{'new':>8}{'new/old':>9}  range over pairs")
    for key in keys:
        old = [r[key] for r in runs["old"] if key in r]
        new = [r[key] for r in runs["new"] if key in r]
        row = {"phase": key[0], "candidate": key[1], "old": statistics.median(old) if old else None,
               "new": statistics.median(new) if new else None, "old_runs": old, "new_runs": new}
        if old and new:
            ratios = [b / a for a, b in zip(old, new, strict=True)]
            row |= {"ratio": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios)}
        fmt = lambda x: f"{x:>8.1f}" if x is not None else f"{'-':>8}"  # noqa: E731
        ratio = (f"{row['ratio']:>9.3f}  {row['ratio_min']:.3f}-{row['ratio_max']:.3f}" if "ratio" in row
                 else f"{'-':>9}")
        print(f"{key[0]:<22}{key[1]:<28}{fmt(row['old'])}{fmt(row['new'])}{ratio}")
        summary.append(row)
    if args.json:
        args.json.write_text(json.dumps({"old": names["old"], "new": names["new"],
                                         "bench_args": BENCH + extra, "pairs": args.pairs, "rows": summary},
                                        indent=1))


if __name__ == "__main__":
    main()
