"""The `plas-sweep` command: list what a sweep would run, price CVAE sharing, (re)build a sweep's summary,
print a sweep as `plas-batched` commands (the jobs that share a dataset as members of one process)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

import pandas as pd
import torch
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from plas.cli import fail
from plas.config import SettingError, check_overrides, composition_error
from plas.sweeps.batched import batched_commands
from plas.sweeps.cost import compute_cost
from plas.sweeps.grid import expand_sweep, resolve_jobs, sweep_tree
from plas.sweeps.summary import (
    BEST_KEYS,
    TABLE_COLUMNS,
    best_per_dataset,
    grouped,
    overview,
    sweep_rows,
    write_table,
)
from plas.utils import unwritable


# ---- the command -------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="plas-sweep", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    ls = sub.add_parser("list", help="the jobs a sweep from sweeps/sweep/ would run (nothing is run)")
    ls.add_argument("name", help="e.g. figure6, figure7, tables2-3, tables4-5")
    ls.add_argument("overrides", nargs="*", help="narrowing, e.g. dataset=hopper-medium seed=0")
    ls.add_argument("--resolve", action="store_true", help="compose each job to show resolved settings")
    co = sub.add_parser("cost",
                        help="what CVAE sharing saves on a sweep (gradient steps priced on this machine)")
    co.add_argument("name")
    co.add_argument("overrides", nargs="*")
    co.add_argument("--steps", type=int, default=100, help="steps per timing (default 100)")
    co.add_argument("--repeats", type=int, default=3)
    co.add_argument("--threads", type=int, default=1,
                    help="torch threads per job (default 1: a sweep runs one job per core)")
    bt = sub.add_parser("batched",
                        help="the sweep as plas-batched commands, one process per group of jobs that differ "
                             "only in seed / max latent action / epsilon (printed, not run)")
    bt.add_argument("name")
    bt.add_argument("overrides", nargs="*",
                    help="narrowing or shared settings, e.g. dataset=hopper-medium device=cuda")
    bt.add_argument("--out", default=None,
                    help="member k of group G writes OUT/G/k (default outputs/batched/NAME)")
    sm = sub.add_parser("summary", help="(re)build and print a multirun directory's summary table")
    sm.add_argument("sweep_dir")
    sm.add_argument("--by", default="dataset,max_latent_action,epsilon,policy_steps",
                    help="columns shown beside each configuration (settings digest / data fingerprint), "
                         "whose completed runs are pooled: mean/std/number of seeds")
    sm.add_argument("--best", metavar="KEY", choices=sorted(BEST_KEYS),
                    help="per dataset, among configurations that differ only in KEY, the KEY value with the "
                         "best mean score (among those with the most seeds)")
    sm.add_argument("--score", default="final_normalized_score",
                    choices=["final_normalized_score", "last_k_normalized_score", "final_return"])
    a = ap.parse_args(argv)
    if a.cmd == "summary":
        return summary(a)
    for option, value, least in (("--steps", getattr(a, "steps", 1), 1),
                                 ("--repeats", getattr(a, "repeats", 1), 1),
                                 ("--threads", getattr(a, "threads", 1), 1)):
        if value < least:
            fail("plas-sweep", f"{option} must be at least {least}, got {value}")
    if a.cmd == "batched" and a.out and (problem := unwritable(Path(a.out))):
        fail("plas-sweep", f"--out {a.out}: cannot be written ({problem})")
    try:  # the schema's checks of the overrides, then what Hydra raises composing the sweep: one line each
        check_overrides(a.overrides)
        return expand(a)
    except SettingError as e:
        fail("plas-sweep", str(e))
    except (HydraException, OmegaConfBaseException) as e:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        fail("plas-sweep", composition_error(e))


def expand(a: argparse.Namespace) -> int:
    """list, cost and batched: the sweep's jobs composed, timed or grouped into plas-batched commands."""
    if a.cmd == "list":
        jobs = expand_sweep(a.name, a.overrides)
        # (composed before anything is printed: a bad override fails here)
        tree = sweep_tree(a.name, a.overrides)
        if a.resolve:
            for i, r in enumerate(resolve_jobs(a.name, jobs)):
                print(f"#{i:<4d} {' '.join(r['overrides'])}  ->  max_latent_action={r['max_latent_action']} "
                      f"epsilon={r['epsilon']} cvae={r['cvae_hidden']}")
        else:
            for i, job in enumerate(jobs):
                print(f"#{i:<4d} {' '.join(job)}")
        print(f"{len(jobs)} jobs in {tree} (nothing was run; the exact list with run "
              f"directories: plas -m +sweep={a.name} {' '.join(a.overrides)} hydra/launcher=list)")
        return 0
    if a.cmd == "cost":
        torch.set_num_threads(a.threads)
        c = compute_cost(a.name, a.overrides, a.steps, a.repeats)
        for k, v in c["rates_steps_per_s"].items():
            print(f"{k:>40s}: {v} steps/s")
        print(f"{c['jobs']} jobs; CVAE trainings {c['cvae_trainings_shared']} shared vs "
              f"{c['cvae_trainings_unshared']} unshared; CVAE phases {c['cvae_hours_shared']:.1f} h vs "
              f"{c['cvae_hours_unshared']:.1f} h, policy phases {c['policy_hours']:.1f} h ({c['threads']} "
              f"threads, evaluation not counted): sharing saves {100 * c['saved_fraction']:.0f}% of the "
              "sweep's gradient compute")
        return 0
    if a.cmd == "batched":
        commands = batched_commands(a.name, a.overrides, a.out)
        for cmd in commands:
            print(shlex.join(cmd))
        members = sum(len(c[c.index("--members") + 1].split(",")) for c in commands)  # the seed list's length
        print(f"# {len(commands)} processes, {members} runs (run them one after another on a GPU, e.g. "
              f"plas-sweep batched {a.name} | sh; plas-sweep summary on the --out directory collects them)")
        return 0
    raise ValueError(f"unknown command {a.cmd!r}")


def summary(a: argparse.Namespace) -> int:
    """The sweep's summary table, rebuilt from its run directories, and its overview."""
    sweep_dir = Path(a.sweep_dir)
    if not sweep_dir.is_dir():
        fail("plas-sweep", f"no directory {sweep_dir}")
    by = [c for c in a.by.split(",") if c]
    if unknown := [c for c in by if c not in TABLE_COLUMNS]:
        fail("plas-sweep",
             f"--by: no column {unknown[0]!r} in the summary table ({', '.join(TABLE_COLUMNS)})")
    try:
        write_table(sweep_dir)
    except OSError as e:  # a read-only sweep, a full disk, a folder where summary.csv goes
        fail("plas-sweep", f"cannot write the summary table: {e.filename2 or e.filename}: {e.strerror or e}")
    df = pd.DataFrame(sweep_rows(sweep_dir), columns=list(TABLE_COLUMNS))
    print("\n".join(overview(df)))
    with pd.option_context("display.width", 200, "display.max_columns", None):
        if a.best:
            best, left_out = best_per_dataset(df, a.best, sweep_dir, a.score)
            print(f"best {a.best} per dataset and family of configurations that differ only in it (same "
                  f"data), by mean {a.score}; 'others' is the digest of the family's other settings:")
            print(best.to_string(index=False) if len(best) else "(no configuration)")
            if len(left_out):
                print(f"left out of --best: {len(left_out)} runs whose .hydra/config.yaml is missing, "
                      f"unusable or does not give their settings digest: {', '.join(left_out['job'])}")
        elif len(df):
            table = grouped(df, by, a.score)
            print(f"one row per configuration; mean/std of {a.score} over its seeds:")
            print(table.to_string(index=False) if len(table) else "(no completed run with a settings digest)")
    print(f"table: {sweep_dir / 'summary.csv'} and summary.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
