"""`aggregate`: rliable's interquartile mean and optimality gap with stratified bootstrap confidence
intervals for Latent and Latent+P across tasks, and the probability that Latent+P improves on Latent."""

from __future__ import annotations

import functools
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pandas.util._decorators as pandas_decorators

from analysis.common import choose_configs, included_frame, plt, save_figure, write_table
from analysis.runs import RunRecord


def _import_rliable():
    """rliable needs arch < 8, whose import fails under pandas 3 (it calls pandas' private
    deprecate_kwarg without the warning class pandas 3 requires). The decorator is only applied at import,
    so supplying that argument for the duration of the import is enough; nothing else is changed."""
    try:
        from rliable import library, metrics
        return library, metrics
    except TypeError:
        original = pandas_decorators.deprecate_kwarg

        @functools.wraps(original)
        def compat(*args, **kwargs):
            return original(FutureWarning, *args, **kwargs) if args and isinstance(args[0], str) \
                else original(*args, **kwargs)

        pandas_decorators.deprecate_kwarg = compat
        try:
            for mod in [m for m in sys.modules if m == "arch" or m.startswith(("arch.", "rliable"))]:
                del sys.modules[mod]  # the failed import left half-initialised modules behind
            from rliable import library, metrics
        finally:
            pandas_decorators.deprecate_kwarg = original
        return library, metrics


def score_matrices(df: pd.DataFrame) -> tuple[dict[str, np.ndarray], list[str], int, list[str]]:
    """{setting: (runs x tasks) matrix of normalised score / 100} over the tasks both settings have; rliable
    needs the same number of runs per task, so each task keeps its first n seeds (n = the smallest count).
    Returns (matrices, tasks, n, notes)."""
    notes = []
    df = df.dropna(subset=["normalized_score"])
    df = df.assign(task=[r if r == d else f"{r} [{d}]" for r, d in zip(df.paper_row, df.dataset, strict=True)])
    tasks_by = {s: set(df.loc[df.setting == s, "task"]) for s in ("Latent", "Latent+P")}
    tasks = sorted(tasks_by["Latent"] & tasks_by["Latent+P"])
    for s, t in tasks_by.items():
        if t - set(tasks):
            notes.append(f"left out (no runs of the other setting): {s} on {', '.join(sorted(t - set(tasks)))}")
    if not tasks:
        return {}, [], 0, notes
    counts = df[df.task.isin(tasks)].groupby(["setting", "task"]).size()
    n = int(counts.min())
    if counts.max() > n:
        notes.append(f"runs per task cut to {n} (the smallest count; first seeds kept) for the stratified bootstrap")
    mats = {}
    for s in ("Latent", "Latent+P"):
        cols = [df[(df.setting == s) & (df.task == t)].sort_values("seed")["normalized_score"].to_numpy()[:n]
                for t in tasks]
        mats[s] = np.stack(cols, axis=1) / 100.0
    return mats, tasks, n, notes


def run(runs: list[RunRecord], out: Path, header: str, reps: int, seed: int, confidence: float) -> str:
    df = choose_configs(included_frame(runs), "best")
    mats, tasks, n, notes = score_matrices(df)
    if not mats:
        return "\n".join(["aggregate: no task has completed runs of both Latent and Latent+P: nothing to do"]
                         + [f"  {x}" for x in notes])
    library, metrics = _import_rliable()
    # rliable's bootstraps draw from numpy's global generator; seed it so the intervals are reproducible.
    np.random.seed(seed)
    rs = np.random.RandomState(seed)

    def agg(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_optimality_gap(x, gamma=1.0)])

    with warnings.catch_warnings():  # arch's notice that RandomState will give way to Generator
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        points, intervals = library.get_interval_estimates(mats, agg, reps=reps,
                                                           confidence_interval_size=confidence, random_state=rs)
        pair = "Latent+P,Latent"
        p_points, p_int = library.get_interval_estimates({pair: [mats["Latent+P"], mats["Latent"]]},
                                                         metrics.probability_of_improvement, reps=reps,
                                                         confidence_interval_size=confidence, random_state=rs)
    rows = []
    for s in mats:
        for i, metric in enumerate(("IQM", "optimality gap")):
            rows.append({"metric": metric, "setting": s, "estimate": points[s][i], "ci_low": intervals[s][0, i],
                         "ci_high": intervals[s][1, i]})
    rows.append({"metric": "P(Latent+P > Latent)", "setting": pair, "estimate": float(p_points[pair]),
                 "ci_low": float(np.ravel(p_int[pair])[0]), "ci_high": float(np.ravel(p_int[pair])[1])})
    table = pd.DataFrame(rows)
    table["tasks"], table["runs_per_task"], table["reps"], table["confidence"] = len(tasks), n, reps, confidence
    scale = {"IQM": 100.0, "optimality gap": 100.0}  # shown on the 0-100 normalised-score scale
    shown = table.assign(**{c: [f"{v * scale.get(m, 1):.2f}" for v, m in zip(table[c], table.metric, strict=True)]
                            for c in ("estimate", "ci_low", "ci_high")})
    note = (f"{header}; tasks: {', '.join(tasks)}; {n} runs per task; {reps} stratified bootstrap replications, "
            f"{confidence:.0%} intervals; IQM and optimality gap (gamma = 100) in normalised-score points, "
            "probability of improvement as a probability")
    md = write_table(table, out, "aggregate", "Aggregate metrics (rliable)", note, shown)
    _plot(table, out)
    return "\n".join([md] + [f"  {x}" for x in notes] + [f"  wrote {out / 'aggregate.png'}"])


def _plot(table: pd.DataFrame, out: Path) -> None:
    metrics_ = list(table.metric.unique())
    colors = {"Latent": "tab:blue", "Latent+P": "tab:orange"}
    fig, axes = plt.subplots(1, len(metrics_), figsize=(3.4 * len(metrics_), 2.2), squeeze=False)
    for ax, m in zip(axes[0], metrics_, strict=True):
        d = table[table.metric == m].reset_index(drop=True)
        k = 1.0 if m.startswith("P(") else 100.0
        for i, r in d.iterrows():
            ax.plot([r.ci_low * k, r.ci_high * k], [i, i], lw=6, alpha=0.5, solid_capstyle="butt",
                    color=colors.get(r.setting, "tab:green"))
            ax.plot([r.estimate * k], [i], "k|", ms=12)
        ax.set_xlabel("probability" if k == 1.0 else "normalised score")
        ax.set_yticks(range(len(d)), d.setting)
        ax.set_ylim(-0.7, len(d) - 0.3)
        ax.set_title(m, fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "aggregate.png")
