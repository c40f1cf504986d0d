"""`python -m analysis <command>` (also `plas-analysis`): tables, sensitivity, ablation, mmd, curves, \
aggregate."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from analysis import aggregate, figures, inventory, mmd, tables
from analysis import runs as R
from analysis.common import NothingUsable, Outputs

COMMANDS = {
    "tables": "Tables 2-5: this run set's Latent / Latent+P beside the paper's numbers and its own BC "
              "baseline",
    "sensitivity": "Figure 6: normalised score vs max latent action, one panel per dataset",
    "ablation": "Figure 7: normalised score vs max perturbation epsilon, one panel per dataset",
    "mmd": "Figures 8 and 9: the appendix's MMD simulations (no runs needed)",
    "curves": "learning curves: normalised score vs step per dataset and configuration",
    "aggregate": "rliable IQM, optimality gap and P(Latent+P > Latent) with stratified bootstrap CIs",
}


# The files each command writes (their names are fixed): an invocation deletes these in --out before moving
# its own in, so that no figure or table of an earlier invocation is left beside the new ones.
OWNED = {
    "tables": ("table[2345].*", "table[2345]_configs.*", "paper_consistency.*"),
    "sensitivity": ("figure6.*", "figure6_*"),
    "ablation": ("figure7.*", "figure7_*"),
    "mmd": ("figure8.*", "figure8_*", "figure9.*", "figure9_*", "mmd.csv", "mmd_with_sem.csv"),
    "curves": ("curves.*", "curves_*"),
    "aggregate": ("aggregate.*", "aggregate_*"),
}
RUN_FILES = ("runs.csv", "configurations.csv")
MAX_POINTS = 10_000  # mmd --points: a curve's grid (the defaults are 121 and 241); more only takes longer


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
        c.add_argument("--out", type=Path, default=None,
                       help=f"output folder (default outputs/analysis/{name})")
        c.add_argument("--dpi", type=int, default=200,
                       help="resolution of the PNG figures (PDF and SVG are vector)")
        if name == "mmd":
            c.add_argument("--samples", type=int, default=10, help="samples per distribution in one estimate")
            c.add_argument("--repeats", type=int, default=500, help="estimates averaged per point")
            c.add_argument("--sigmas", type=_floats, default=None,
                           help="kernel sigmas (default 0.1,1,5,10,20)")
            c.add_argument("--points", type=int, default=None,
                           help="grid points per curve (default 121 for Figure 8, 241 for Figure 9)")
            c.add_argument("--spread", choices=("std", "var"), default="std",
                           help="read N(m, v) with v a standard deviation (default) or a variance")
            c.add_argument("--seed", type=int, default=0)
            continue
        c.add_argument("paths", nargs="+", type=Path,
                       help="run or multirun directories (searched recursively)")
        c.add_argument("--metric", choices=("final", "last-k"), default="final",
                       help="the number each run contributes: its final evaluation (default) or the mean "
                            "of its last k evaluations")
        c.add_argument("--k", type=int, default=None,
                       help="k for --metric last-k (default: each run's eval.last_k from summary.json)")
        c.add_argument("--dataset", default=None, help="comma-separated dataset names to keep (default all)")
        c.add_argument("--mla", type=_floats, default=None, help="max latent action values to keep")
        c.add_argument("--epsilon", type=_floats, default=None, help="epsilon values to keep")
        c.add_argument("--config", default=None,
                       help="comma-separated configuration ids (or prefixes of the settings digest) to keep")
        if name == "aggregate":
            c.add_argument("--reps", type=int, default=2000,
                           help="bootstrap replications (rliable's default: 50000)")
            c.add_argument("--confidence", type=float, default=0.95)
            c.add_argument("--seed", type=int, default=0)
    return p


def _filter(runs, args) -> tuple[list, str]:
    keep, why = [], []
    names = {d.strip() for d in args.dataset.split(",")} if args.dataset else None
    prefixes = [p.strip() for p in args.config.split(",") if p.strip()] if args.config else None
    for r in runs:
        # no summary.json, or one that cannot be read: which runs it is unknown, so it is listed
        if not r.summary:
            keep.append(r)
            continue
        if names is not None and r.dataset not in names:
            continue
        if args.mla is not None and r.mla is not None and not any(abs(r.mla - v) < 1e-9 for v in args.mla):
            continue
        if args.epsilon is not None and r.epsilon is not None and not any(abs(r.epsilon - v) < 1e-9
                                                                           for v in args.epsilon):
            continue
        if prefixes is not None and not any((r.configuration or "").startswith(p) for p in prefixes):
            continue
        keep.append(r)
    dropped = len(runs) - len(keep)
    if dropped:
        why.append(f"{dropped} run directories outside --dataset/--mla/--epsilon/--config not considered")
    return keep, "; ".join(why)


def _error(command: str, message: str, code: int = 2) -> int:
    print(f"analysis {command}: error: {message}", file=sys.stderr)
    return code


def _check(args) -> str | None:
    """The first bad option, as its one-line error; None when all are fine."""
    if args.dpi < 10 or args.dpi > 2400:
        return "setting '--dpi' must be between 10 and 2400"
    if args.command == "mmd":
        if args.sigmas is not None and not all(math.isfinite(v) and v > 0 for v in args.sigmas):
            return "setting '--sigmas' must be finite numbers > 0 (BEAR's kernel width)"
        if args.points is not None and not 2 <= args.points <= MAX_POINTS:
            return f"setting '--points' must be between 2 and {MAX_POINTS}"
        return None
    if args.metric == "last-k" and args.k is not None and args.k < 1:
        return "setting '--k' must be >= 1"
    if args.metric == "final" and args.k is not None:
        return "'--k' needs '--metric last-k'"
    if args.command == "aggregate" and (args.reps < 1 or not 0 < args.confidence < 1):
        return "settings '--reps' must be >= 1 and '--confidence' in (0, 1)"
    return None


def _mmd(args, out: Path) -> str:
    s = mmd.Settings(samples=args.samples, repeats=args.repeats, spread=args.spread, seed=args.seed)
    if args.sigmas:
        s.sigmas = tuple(args.sigmas)
    if args.points:
        s.fig8_x, s.fig9_x = (*s.fig8_x[:2], args.points), (*s.fig9_x[:2], args.points)
    return mmd.run(out, s, args.dpi)


def _from_runs(args, out: Path) -> str:
    metric = R.Metric(args.metric.replace("last-k", "last_k"), args.k)
    runs, missing = R.load_runs(args.paths, metric)
    gaps = R.sweep_gaps(args.paths, [r.path for r in runs if r.status != R.NOT_SEARCHED])
    runs, filtered = _filter(runs, args)
    print(inventory.report(runs, missing, metric, gaps))
    if filtered:
        print(f"  {filtered}")
    if not any(r.included for r in runs):
        raise NothingUsable(f"no usable run in {', '.join(map(str, args.paths))} ({len(runs)} run "
                            "directories considered, none counted: see the lines above)")
    inventory.runs_frame(runs).to_csv(out / "runs.csv", index=False)
    inventory.configurations_frame(runs).to_csv(out / "configurations.csv", index=False)
    header = f"Number per run: {metric.describe()}"
    if args.command == "tables":
        return tables.run(runs, out, header)
    if args.command == "sensitivity":
        return figures.setting_figure(runs, out, "max_latent_action", "epsilon", "figure6", header, args.dpi)
    if args.command == "ablation":
        return figures.setting_figure(runs, out, "epsilon", "max_latent_action", "figure7", header, args.dpi)
    if args.command == "curves":
        return figures.curves(runs, out, args.dpi)
    return aggregate.run(runs, out, header, args.reps, args.seed, args.confidence, args.dpi)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    problem = _check(args)
    if problem:
        return _error(args.command, problem)
    out = args.out or Path("outputs/analysis") / args.command
    owned = OWNED[args.command] + (() if args.command == "mmd" else RUN_FILES)
    try:
        with Outputs(out, owned) as staged:
            text = _mmd(args, staged.dir) if args.command == "mmd" else _from_runs(args, staged.dir)
            staged.publish()
            text = text.replace(str(staged.dir), str(out))  # the files' final place, not the staging folder
    except NothingUsable as e:
        return _error(args.command, str(e))
    except ValueError as e:  # a setting the simulation refuses (mmd)
        return _error(args.command, str(e))
    except OSError as e:
        return _error(args.command, f"cannot write to '{out}': {e.strerror or e}")
    print(text)
    print(f"files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
