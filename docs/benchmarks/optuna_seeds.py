"""1-seed against 3-seed Optuna trials at the same budget (docs/SWEEPS.md, "Trials of several seeds").

On a Hopper dataset made here (`plas-collect env=hopper level=random size=small`: 50,000 transitions of
uniform random actions, 20 s), R repeated searches of each kind over max latent action
(`+sweep=optuna-mla`, TPE over interval(0.25, 3), no pruner, so every search spends exactly its budget),
each repeat r with its own sampler seed (r) and its own training seeds:

  1-seed: n_trials = 3 * T trials of one seed (seed r), hydra.sweeper.seeds_per_trial=1
  3-seed: n_trials = T trials of three seeds (seeds 3r, 3r + 1, 3r + 2), hydra.sweeper.seeds_per_trial=3

(the same member-steps: 3 * T policy phases each). Reported: each search's winner, how often the repeats pick
the same winner (the winner's nearest value of the paper's grid 0.5 / 1 / 2 / 3), the seconds per trial from
trials.csv (trials after the first, whose CVAEs are then cached), each winner's mean score on three fresh
seeds (100, 101, 102: one plas-batched process per winner), and one K = 3 batched process against K separate
`plas` processes of the same settings. Rerunning the command reads the searches already done.

    OMP_NUM_THREADS=1 python docs/benchmarks/optuna_seeds.py --out /tmp/optuna-seeds   # docs/SWEEPS.md
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

GRID = (0.5, 1.0, 2.0, 3.0)
FRESH = "100,101,102"  # the seeds every search's winner is confirmed on (no search trained on them)


def settings(data: Path, policy_steps: int, cvae_steps: int) -> list[str]:
    return ["dataset=hopper-random", f"dataset.path={data}", "cvae.hidden=[64,64]", "policy.hidden=[64,64]",
            "perturbation.hidden=[64,64]", f"cvae.steps={cvae_steps}", f"policy.steps={policy_steps}",
            f"eval.every={policy_steps // 4}", "eval.episodes=5", "eval.last_k=2",
            f"log.every={policy_steps}", f"checkpoint.every={policy_steps}", "device=cpu"]


def run(cmd: list[str], env: dict) -> tuple[float, str]:
    start = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-3000:]}")
    return time.perf_counter() - start, r.stdout


def search(out: Path, common: list[str], env: dict, kind: int, r: int, trials: int) -> dict:
    folder = out / f"k{kind}" / f"r{r}"
    seed = r if kind == 1 else kind * r
    cmd = [sys.executable, "-m", "plas", "-m", "+sweep=optuna-mla", *common, f"seed={seed}",
           f"hydra.sweep.dir={folder}", f"hydra.sweeper.seeds_per_trial={kind}",
           f"hydra.sweeper.n_trials={trials}",
           f"hydra.sweeper.sampler.seed={r}", "hydra/sweeper/pruner=none"]
    if len(complete(folder)) < trials:  # (a search done by an earlier invocation is read, not run again)
        run(cmd, env)
    rows = complete(folder)
    best = max(rows, key=lambda row: float(row["value"]))
    durations = [parse_duration(row["duration"]) for row in rows]
    return {"kind": kind, "r": r, "winner": float(best["params_policy.max_latent_action"]),
            "value": float(best["value"]), "seconds_per_trial": statistics.median(durations[1:] or durations),
            "trial_seconds": sum(durations)}


def complete(folder: Path) -> list[dict]:
    try:
        return [row for row in csv.DictReader((folder / "trials.csv").open()) if row["state"] == "COMPLETE"]
    except FileNotFoundError:
        return []


def confirm(out: Path, common: list[str], env: dict, res: dict, seeds: str) -> float:
    """The winner's mean final normalised score on fresh seeds (one plas-batched process; members done by an
    earlier invocation are not trained again)."""
    folder = out / "confirm" / f"k{res['kind']}" / f"r{res['r']}"
    run(["plas-batched", "--members", f"seed={seeds}", "--out", str(folder), *common,
         f"policy.max_latent_action={res['winner']!r}"], env)
    scores = [json.loads((folder / str(k) / "summary.json").read_text())["final_normalized_score"]
              for k in range(len(seeds.split(",")))]
    return statistics.mean(scores)


def parse_duration(text: str) -> float:
    """pandas' Timedelta text ('0 days 00:00:07.542798') in seconds."""
    days, _, clock = text.partition(" days ")
    h, m, s = clock.split(":")
    return int(days) * 86400 + int(h) * 3600 + int(m) * 60 + float(s)


def nearest(value: float) -> float:
    return min(GRID, key=lambda g: abs(g - value))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--trials", type=int, default=4, help="T: the 3-seed searches' trials (1-seed: 3 T)")
    parser.add_argument("--policy-steps", type=int, default=2000)
    parser.add_argument("--cvae-steps", type=int, default=1000)
    args = parser.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PLAS_CVAE_CACHE": str(out / "cvae_cache"), "OMP_NUM_THREADS": "1",
           "PLAS_DATA_DIR": str(out / "datasets")}
    data = out / "hopper-random-small.hdf5"
    if not data.is_file():
        run(["plas-collect", "env=hopper", "level=random", "size=small", f"out={data}",
             f"work_dir={out / 'collect'}", "progress=false"], env)
    common = settings(data, args.policy_steps, args.cvae_steps)
    print(f"# {args.repeats} repeats; budget {3 * args.trials} policy phases of {args.policy_steps} steps "
          f"per search; {' '.join(common[2:])}", flush=True)

    # one K = 3 batched process against three separate `plas` processes (the CVAEs cached first; the runs
    # trained afresh at every invocation: a completed run would be skipped)
    fixed = [*common, "policy.max_latent_action=1"]
    for folder in ("batched", "separate"):
        shutil.rmtree(out / folder, ignore_errors=True)
    run(["plas-batched", "--members", "seed=900,901,902", "--out", str(out / "warm"), *fixed], env)
    batched, _ = run(["plas-batched", "--members", "seed=900,901,902", "--out", str(out / "batched"),
                      *fixed], env)
    separate = sum(run([sys.executable, "-m", "plas", *fixed, f"seed={s}",
                        f"hydra.run.dir={out / 'separate' / str(s)}"], env)[0] for s in (900, 901, 902))
    print(f"K = 3 members, one process: {batched:.1f} s; three separate `plas` processes: {separate:.1f} s "
          f"(CVAEs cached)", flush=True)

    results = []
    for r in range(args.repeats):
        for kind, trials in ((1, 3 * args.trials), (3, args.trials)):
            res = search(out, common, env, kind, r, trials)
            res["fresh"] = confirm(out, common, env, res, FRESH)
            results.append(res)
            print(f"{kind}-seed search {r}: winner max latent action {res['winner']:.3f} (value "
                  f"{res['value']:.2f}; on seeds {FRESH}: {res['fresh']:.2f}), {res['trial_seconds']:.0f} s "
                  f"of trials, {res['seconds_per_trial']:.1f} s per trial", flush=True)

    print("\n| trials | searches | winners (max latent action) | winner's nearest of 0.5/1/2/3 | "
          f"most common | winners' mean score on seeds {FRESH} | s per trial (median) | "
          "s of trials per search |")
    print("|---|---|---|---|---|---|---|---|")
    for kind, trials in ((1, 3 * args.trials), (3, args.trials)):
        mine = [x for x in results if x["kind"] == kind]
        bins = collections.Counter(nearest(x["winner"]) for x in mine)
        value, count = bins.most_common(1)[0]
        winners = ", ".join(f"{x['winner']:.2f}" for x in mine)
        grid = ", ".join(f"{nearest(x['winner']):g}" for x in mine)
        print(f"| {trials} x {kind} seed{'s' if kind > 1 else ''} | {len(mine)} | {winners} | {grid} | "
              f"{value:g}: {count} of {len(mine)} | {statistics.mean(x['fresh'] for x in mine):.2f} | "
              f"{statistics.median(x['seconds_per_trial'] for x in mine):.1f} | "
              f"{statistics.mean(x['trial_seconds'] for x in mine):.0f} |")


if __name__ == "__main__":
    main()
