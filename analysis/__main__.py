"""`python -m analysis <command>` (also `plas-analysis`): tables, sensitivity, ablation, mmd, curves, aggregate."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from analysis import aggregate, figures, mmd, tables
from analysis import runs as R

COMMANDS = {
    "tables": "Tables 2-5: this run set's Latent / Latent+P beside the paper's numbers",
    "sensitivity": "Figure 6: normalised score vs max latent action, one panel per dataset",
    "ablation": "Figure 7: normalised score vs max perturbation epsilon, one panel per dataset",
    "mmd": "Figures 8 and 9: the appendix's MMD simulations (no runs needed)",
    "curves": "learning curves: normalised score vs step per dataset and setting",
    "aggregate": "rliable IQM, optimality gap and P(Latent+P > Latent) with stratified bootstrap CIs",
}


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m analysis", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="command")
    for name, help_ in COMMANDS.items():
        c = sub.add_parser(name, help=help_, description=help_)
        c.add_argument("--out", type=Path, default=None, help=f"output folder (default outputs/analysis/{name})")
        if name == "mmd":
            c.add_argument("--samples", type=int, default=10, help="samples per distribution in one estimate")
            c.add_argument("--repeats", type=int, default=500, help="estimates averaged per point")
            c.add_argument("--sigmas", type=_floats, default=None, help="kernel sigmas (default 0.1,1,5,10,20)")
            c.add_argument("--points", type=int, default=None,
                           help="grid points per curve (default 121 for Figure 8, 241 for Figure 9)")
            c.add_argument("--spread", choices=("std", "var"), default="std",
                           help="read N(m, v) with v a standard deviation (default) or a variance")
            c.add_argument("--seed", type=int, default=0)
            continue
        c.add_argument("paths", nargs="+", type=Path, help="run or multirun directories (searched recursively)")
        c.add_argument("--metric", choices=("final", "last-k"), default="final",
                       help="the number each run contributes: its final evaluation (default) or the mean of its "
                            "last k evaluations")
        c.add_argument("--k", type=int, default=None,
                       help="k for --metric last-k (default: each run's eval.last_k from summary.json)")
        c.add_argument("--dataset", default=None, help="comma-separated dataset names to keep (default all)")
        c.add_argument("--mla", type=_floats, default=None, help="max latent action values to keep")
        c.add_argument("--epsilon", type=_floats, default=None, help="epsilon values to keep")
        if name == "aggregate":
            c.add_argument("--reps", type=int, default=2000, help="bootstrap replications (rliable's default: 50000)")
            c.add_argument("--confidence", type=float, default=0.95)
            c.add_argument("--seed", type=int, default=0)
    return p


def _filter(runs, args) -> tuple[list, str]:
    keep, why = [], []
    names = {d.strip() for d in args.dataset.split(",")} if args.dataset else None
    for r in runs:
        if names is not None and r.dataset not in names:
            continue
        if args.mla is not None and r.mla is not None and not any(abs(r.mla - v) < 1e-9 for v in args.mla):
            continue
        if args.epsilon is not None and r.epsilon is not None and not any(abs(r.epsilon - v) < 1e-9
                                                                           for v in args.epsilon):
            continue
        keep.append(r)
    dropped = len(runs) - len(keep)
    if dropped:
        why.append(f"{dropped} run directories outside --dataset/--mla/--epsilon not considered")
    return keep, "; ".join(why)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    out = args.out or Path("outputs/analysis") / args.command
    out.mkdir(parents=True, exist_ok=True)
    if args.command == "mmd":
        s = mmd.Settings(samples=args.samples, repeats=args.repeats, spread=args.spread, seed=args.seed)
        if args.sigmas:
            s.sigmas = tuple(args.sigmas)
        if args.points:
            s.fig8_x, s.fig9_x = (*s.fig8_x[:2], args.points), (*s.fig9_x[:2], args.points)
        try:
            print(mmd.run(out, s))
        except ValueError as e:
            print(f"analysis mmd: error: {e}", file=sys.stderr)
            return 2
        return 0

    if args.metric == "last-k" and args.k is not None and args.k < 1:
        print("analysis: error: setting '--k' must be >= 1", file=sys.stderr)
        return 2
    if args.metric == "final" and args.k is not None:
        print("analysis: error: '--k' needs '--metric last-k'", file=sys.stderr)
        return 2
    if args.command == "aggregate" and (args.reps < 1 or not 0 < args.confidence < 1):
        print("analysis: error: settings '--reps' must be >= 1 and '--confidence' in (0, 1)", file=sys.stderr)
        return 2
    metric = R.Metric(args.metric.replace("last-k", "last_k"), args.k)
    runs, missing = R.load_runs(args.paths, metric)
    gaps = R.sweep_gaps(args.paths, [r.path for r in runs])
    runs, filtered = _filter(runs, args)
    print(R.report(runs, missing, metric, gaps))
    if filtered:
        print(f"  {filtered}")
    R.runs_frame(runs).to_csv(out / "runs.csv", index=False)
    header = f"Number per run: {metric.describe()}"
    if args.command == "tables":
        print(tables.run(runs, out, header))
    elif args.command == "sensitivity":
        print(figures.setting_figure(runs, out, "max_latent_action", "epsilon", "figure6",
                                     "Figure 6: sensitivity to the max latent action", header))
    elif args.command == "ablation":
        print(figures.setting_figure(runs, out, "epsilon", "max_latent_action", "figure7",
                                     "Figure 7: ablation of the perturbation layer", header))
    elif args.command == "curves":
        print(figures.curves(runs, out))
    elif args.command == "aggregate":
        print(aggregate.run(runs, out, header, args.reps, args.seed, args.confidence))
    print(f"files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
