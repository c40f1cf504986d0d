"""Sweeps: each multirun job's wrapper (Optuna reporting, failure record, the sweep's summary table), listing
what a sweep in sweeps/ would run, and the `plas-sweep` command (list, summary)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import yaml

from plas.utils import file_lock

TABLE_COLUMNS = ("job", "overrides", "dataset", "seed", "max_latent_action", "epsilon", "status",
                 "final_normalized_score", "last_k_normalized_score", "final_return", "cvae_reused",
                 "policy_steps_done", "policy_steps", "wall_seconds", "error")
FAILED_DIR = ".failed_jobs"  # records of jobs refused before they wrote a summary.json


# ---- one job of a multirun ---------------------------------------------------------------------------
def multirun_job(cfg, task):
    """Run one multirun job: hand an Optuna trial's reporting hook to the run, record a failure that left
    no summary.json, and refresh the sweep's summary table whatever happens (other jobs' rows are kept)."""
    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.get()
    run_dir, sweep_dir = Path(hc.runtime.output_dir), Path(str(hc.sweep.dir))
    record = sweep_dir / FAILED_DIR / (_job_name(run_dir, sweep_dir).replace("/", "__") + ".json")
    try:
        hook = None
        if str(hc.sweeper.get("_target_", "")).startswith("hydra_plugins.plas_optuna_sweeper"):
            from plas.sweep_optuna import trial_hook

            hook = trial_hook(hc)
        result = task(cfg, on_eval=hook)
        record.unlink(missing_ok=True)
        return result
    except BaseException as e:
        if not (run_dir / "summary.json").is_file():
            record.parent.mkdir(parents=True, exist_ok=True)
            record.write_text(json.dumps({"job": _job_name(run_dir, sweep_dir), "status": "failed",
                                          "overrides": " ".join(hc.overrides.task),
                                          "error": f"{type(e).__name__}: {e}"}))
        raise
    finally:
        try:
            write_table(sweep_dir)
        except Exception as e:  # the table is a convenience; it must never turn a finished job into a failure
            print(f"[plas] could not update {sweep_dir / 'summary.csv'}: {e}", file=sys.stderr)


def _job_name(run_dir: Path, sweep_dir: Path) -> str:
    try:
        return str(Path(run_dir).resolve().relative_to(Path(sweep_dir).resolve()))
    except ValueError:
        return str(run_dir)


# ---- the summary table -------------------------------------------------------------------------------
def collect(sweep_dir: Path) -> list[dict]:
    """One row per job of the sweep: its summary.json (any status, including a killed job's `running`) and
    its command-line overrides, plus the jobs refused before writing one."""
    sweep_dir = Path(sweep_dir)
    rows = []
    for path in sorted(sweep_dir.rglob("summary.json")):
        try:
            summary = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        overrides_file = path.parent / ".hydra" / "overrides.yaml"
        overrides = yaml.safe_load(overrides_file.read_text()) if overrides_file.is_file() else []
        rows.append({**summary, "job": _job_name(path.parent, sweep_dir),
                     "overrides": " ".join(o for o in overrides or [] if not o.startswith("+sweep="))})
    for path in sorted((sweep_dir / FAILED_DIR).glob("*.json")):
        try:
            rows.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return rows


def write_table(sweep_dir: Path) -> Path:
    """summary.csv and summary.md in the sweep directory, rebuilt from the jobs' files under a lock, so jobs
    ending at the same time (joblib, Slurm) each leave a complete table."""
    import pandas as pd

    sweep_dir = Path(sweep_dir)
    with file_lock(sweep_dir / ".summary.lock"):
        df = pd.DataFrame(collect(sweep_dir), columns=list(TABLE_COLUMNS))
        df.to_csv(sweep_dir / "summary.csv.tmp", index=False)
        (sweep_dir / "summary.csv.tmp").replace(sweep_dir / "summary.csv")
        counts = df["status"].value_counts().to_dict() if len(df) else {}
        text = (f"# {sweep_dir}\n\n{len(df)} jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
                + "\n\n" + _markdown(df.drop(columns=["error"])) + "\n")
        (sweep_dir / "summary.md.tmp").write_text(text)
        (sweep_dir / "summary.md.tmp").replace(sweep_dir / "summary.md")
    return sweep_dir / "summary.csv"


def _markdown(df) -> str:
    def cell(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def grouped(df, by: list[str], score: str = "final_normalized_score"):
    """Mean, std and count of `score` over seeds for each setting (completed jobs only)."""
    done = df[df["status"] == "completed"]
    return done.groupby(by, dropna=False)[score].agg(["mean", "std", "count"]).reset_index()


def best_per_dataset(df, key: str, score: str = "final_normalized_score"):
    """Tables 4-5: for each dataset, the value of `key` with the best mean score over seeds."""
    g = grouped(df, ["dataset", key], score)
    return g.loc[g.groupby("dataset")["mean"].idxmax()].reset_index(drop=True)


# ---- listing -----------------------------------------------------------------------------------------
def expand_sweep(name: str, overrides: list[str] = ()) -> list[list[str]]:
    """The jobs `plas -m +sweep=NAME OVERRIDES` would launch (each a list of overrides), as Hydra's basic
    sweeper expands them: the sweep file's hydra.sweeper.params, the command line winning for the same key."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from plas.app import CONFIG_DIR

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[f"+sweep={name}"], return_hydra_config=True)
    params = [f"{k}={v}" for k, v in (cfg.hydra.sweeper.get("params") or {}).items()]
    parsed = OverridesParser.create().parse_overrides(params + list(overrides))
    return [job + [f"+sweep={name}"] for job in BasicSweeper.split_arguments(parsed, None)[0]]


def resolve_jobs(name: str, jobs: list[list[str]]) -> list[dict]:
    """Each job's settings as its composed config resolves them (dataset files set their own defaults)."""
    from hydra import compose, initialize_config_dir

    from plas.app import CONFIG_DIR

    out = []
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        for job in jobs:
            c = compose("config", overrides=job)
            out.append({"overrides": job, "dataset": str(c.dataset.name), "seed": int(c.seed),
                        "max_latent_action": float(c.policy.max_latent_action),
                        "epsilon": float(c.perturbation.epsilon), "cvae_hidden": list(c.cvae.hidden),
                        "cvae_steps": int(c.cvae.steps), "cvae_batch": int(c.cvae.batch_size),
                        "policy_hidden": list(c.policy.hidden), "policy_steps": int(c.policy.steps),
                        "policy_batch": int(c.policy.batch_size), "perturbation_hidden": list(c.perturbation.hidden)})
    return out


def compute_cost(name: str, overrides: list[str] = (), steps: int = 100, repeats: int = 3) -> dict:
    """What CVAE sharing saves on a sweep: the jobs' and distinct CVAEs' gradient steps (from the composed
    configs), priced by steps/s of each network shape measured here at its batch size (plas.bench's synthetic
    Hopper-sized data, round-robin so that all shapes see the same machine load). Evaluation is not priced."""
    import torch

    from plas.algorithm import CVAE, CVAETrainer
    from plas.bench import ACTION_DIM, STATE_DIM, _timed, round_robin, synthetic_buffer
    from plas.bench import make_policy as bench_policy

    jobs = resolve_jobs(name, expand_sweep(name, overrides))
    cvae_of = lambda j: (j["dataset"], j["seed"], tuple(j["cvae_hidden"]), j["cvae_steps"], j["cvae_batch"])  # noqa: E731
    distinct = {cvae_of(j): j for j in jobs}
    shapes_c = {(tuple(j["cvae_hidden"]), j["cvae_batch"]) for j in jobs}
    shapes_p = {(tuple(j["cvae_hidden"]), tuple(j["policy_hidden"]), j["epsilon"] > 0, j["policy_batch"])
                for j in jobs}
    device = torch.device("cpu")
    buffer = synthetic_buffer(device)
    candidates = {}
    for hidden, batch in shapes_c:
        t = CVAETrainer(CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, hidden, 1.0), lr=1e-4, kl_weight=0.5)
        candidates[("cvae", hidden, batch)] = lambda n, t=t, b=batch: _timed(t.update, buffer, b, n)
    for ch, ph, perturbed, batch in shapes_p:
        if ph != (400, 300):
            raise ValueError(f"compute_cost prices the paper's (400, 300) actor/critic only, got {ph}")
        t = bench_policy(CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, ch, 1.0), 0.05 if perturbed else 0.0)
        candidates[("policy", ch, perturbed, batch)] = lambda n, t=t, b=batch: _timed(t.update, buffer, b, n)
    rates = {k: sorted(v)[len(v) // 2] for k, v in round_robin(candidates, steps, repeats).items()}
    cvae_s = lambda j: j["cvae_steps"] / rates[("cvae", tuple(j["cvae_hidden"]), j["cvae_batch"])]  # noqa: E731
    policy_s = sum(j["policy_steps"] / rates[("policy", tuple(j["cvae_hidden"]), j["epsilon"] > 0,
                                               j["policy_batch"])] for j in jobs)
    shared, unshared = sum(cvae_s(j) for j in distinct.values()), sum(cvae_s(j) for j in jobs)
    return {"jobs": len(jobs), "cvae_trainings_shared": len(distinct), "cvae_trainings_unshared": len(jobs),
            "rates_steps_per_s": {" ".join(map(str, k)): round(v, 1) for k, v in rates.items()},
            "cvae_hours_shared": shared / 3600, "cvae_hours_unshared": unshared / 3600,
            "policy_hours": policy_s / 3600, "threads": torch.get_num_threads(),
            "saved_fraction": (unshared - shared) / (unshared + policy_s)}


# ---- the command -------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="plas-sweep", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    ls = sub.add_parser("list", help="the jobs a sweep from sweeps/sweep/ would run (nothing is run)")
    ls.add_argument("name", help="e.g. figure6, figure7, tables2-3, tables4-5")
    ls.add_argument("overrides", nargs="*", help="narrowing, e.g. dataset=hopper-medium seed=0")
    ls.add_argument("--resolve", action="store_true", help="compose each job to show resolved settings")
    co = sub.add_parser("cost", help="what CVAE sharing saves on a sweep (gradient steps priced on this machine)")
    co.add_argument("name")
    co.add_argument("overrides", nargs="*")
    co.add_argument("--steps", type=int, default=100, help="steps per timing (default 100)")
    co.add_argument("--repeats", type=int, default=3)
    co.add_argument("--threads", type=int, default=1,
                    help="torch threads per job (default 1: a sweep runs one job per core)")
    sm = sub.add_parser("summary", help="(re)build and print a multirun directory's summary table")
    sm.add_argument("sweep_dir")
    sm.add_argument("--by", default="dataset,max_latent_action,epsilon",
                    help="group completed jobs by these columns (mean/std/count over seeds)")
    sm.add_argument("--best", metavar="KEY", help="per dataset, the KEY value with the best mean score")
    sm.add_argument("--score", default="final_normalized_score")
    a = ap.parse_args(argv)
    if a.cmd == "list":
        jobs = expand_sweep(a.name, a.overrides)
        if a.resolve:
            for i, r in enumerate(resolve_jobs(a.name, jobs)):
                print(f"#{i:<4d} {' '.join(r['overrides'])}  ->  max_latent_action={r['max_latent_action']} "
                      f"epsilon={r['epsilon']} cvae={r['cvae_hidden']}")
        else:
            for i, job in enumerate(jobs):
                print(f"#{i:<4d} {' '.join(job)}")
        print(f"{len(jobs)} jobs (nothing was run; the exact list with run directories: "
              f"plas -m +sweep={a.name} {' '.join(a.overrides)} hydra/launcher=list)")
        return 0
    if a.cmd == "cost":
        import torch

        torch.set_num_threads(a.threads)
        c = compute_cost(a.name, a.overrides, a.steps, a.repeats)
        for k, v in c["rates_steps_per_s"].items():
            print(f"{k:>40s}: {v} steps/s")
        print(f"{c['jobs']} jobs; CVAE trainings {c['cvae_trainings_shared']} shared vs {c['cvae_trainings_unshared']} "
              f"unshared; CVAE phases {c['cvae_hours_shared']:.1f} h vs {c['cvae_hours_unshared']:.1f} h, policy "
              f"phases {c['policy_hours']:.1f} h ({c['threads']} threads, evaluation not counted): sharing saves "
              f"{100 * c['saved_fraction']:.0f}% of the sweep's gradient compute")
        return 0
    import pandas as pd

    sweep_dir = Path(a.sweep_dir)
    if not sweep_dir.is_dir():
        print(f"plas-sweep: error: no directory {sweep_dir}", file=sys.stderr)
        return 2
    write_table(sweep_dir)
    df = pd.read_csv(sweep_dir / "summary.csv")
    print((sweep_dir / "summary.md").read_text().split("\n\n")[1])
    if len(df):
        table = best_per_dataset(df, a.best, a.score) if a.best else grouped(df, a.by.split(","), a.score)
        print(table.to_string(index=False))
    print(f"table: {sweep_dir / 'summary.csv'} and summary.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
