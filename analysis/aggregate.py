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
from matplotlib.lines import Line2D

from analysis.common import (
    NothingUsable,
    choose_configs,
    included_frame,
    panel_grid,
    save_figure,
    write_table,
)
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
    df = df.assign(task=[r if r == d else f"{r} [{d}]"
                         for r, d in zip(df.paper_row, df.dataset, strict=True)])
    tasks_by = {s: set(df.loc[df.setting == s, "task"]) for s in ("Latent", "Latent+P")}
    tasks = sorted(tasks_by["Latent"] & tasks_by["Latent+P"])
    for s, t in tasks_by.items():
        if t - set(tasks):
            notes.append(f"left out (no runs of the other setting): {s} on "
                         f"{', '.join(sorted(t - set(tasks)))}")
    if not tasks:
        return {}, [], 0, notes
    counts = df[df.task.isin(tasks)].groupby(["setting", "task"]).size()
    n = int(counts.min())
    if counts.max() > n:
        notes.append(f"runs per task cut to {n} (the smallest count; first seeds kept) for the stratified "
                     "bootstrap")
    mats = {}
    for s in ("Latent", "Latent+P"):
        cols = [df[(df.setting == s) & (df.task == t)].sort_values("seed")["normalized_score"].to_numpy()[:n]
                for t in tasks]
        mats[s] = np.stack(cols, axis=1) / 100.0
    return mats, tasks, n, notes


def _chosen(df: pd.DataFrame, tasks: list[str]) -> str:
    """Which configuration each task and setting contributes (the tables' choice), by id and seed count."""
    d = df[df.task.isin(tasks)]
    counts = d.groupby(["task", "setting", "config_id"]).seed.nunique().sort_index()
    return "; ".join(f"{t} {s}: {c} ({k} seeds)" for (t, s, c), k in counts.items())


def run(runs: list[RunRecord], out: Path, header: str, reps: int, seed: int, confidence: float,
        dpi: int) -> str:
    df = choose_configs(included_frame(runs), "best")
    mats, tasks, n, notes = score_matrices(df)
    if not mats:
        raise NothingUsable("no task has counted runs of both Latent and Latent+P"
                            + (f" ({'; '.join(notes)})" if notes else ""))
    library, metrics = _import_rliable()
    # rliable's bootstraps draw from numpy's global generator; seed it so the intervals are reproducible.
    np.random.seed(seed)
    rs = np.random.RandomState(seed)

    def agg(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_optimality_gap(x, gamma=1.0)])

    with warnings.catch_warnings():  # arch's notice that RandomState will give way to Generator
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        points, intervals = library.get_interval_estimates(mats, agg, reps=reps,
                                                           confidence_interval_size=confidence,
                                                           random_state=rs)
        pair = "Latent+P,Latent"
        p_points, p_int = library.get_interval_estimates({pair: [mats["Latent+P"], mats["Latent"]]},
                                                         metrics.probability_of_improvement, reps=reps,
                                                         confidence_interval_size=confidence, random_state=rs)
    rows = []
    for s in mats:
        for i, metric in enumerate(("IQM", "optimality gap")):
            rows.append({"metric": metric, "setting": s, "estimate": points[s][i],
                         "ci_low": intervals[s][0, i], "ci_high": intervals[s][1, i]})
    rows.append({"metric": "P(Latent+P > Latent)", "setting": pair, "estimate": float(p_points[pair]),
                 "ci_low": float(np.ravel(p_int[pair])[0]), "ci_high": float(np.ravel(p_int[pair])[1])})
    table = pd.DataFrame(rows)
    table["tasks"], table["runs_per_task"], table["reps"], table["confidence"] = (len(tasks), n, reps,
                                                                                  confidence)
    # shown on the 0-100 scale with one decimal: scores in normalised-score points, the probability in
    # percent
    shown = table.assign(**{c: [f"{v * 100:.1f}" for v in table[c]]
                            for c in ("estimate", "ci_low", "ci_high")})
    shown["confidence"] = [f"{v:.0%}" for v in table.confidence]
    chosen = df.assign(task=[r if r == d else f"{r} [{d}]"
                             for r, d in zip(df.paper_row, df.dataset, strict=True)])
    note = (f"{header}; tasks: {', '.join(tasks)}; {n} runs (seeds) per task; {reps} stratified bootstrap "
            f"replications, {confidence:.0%} intervals; IQM and optimality gap (gamma = 100) in "
            "normalised-score points, the probability of improvement in percent; one configuration per task "
            f"and setting, chosen as in the tables: {_chosen(chosen, tasks)}")
    md = write_table(table, out, "aggregate", "Aggregate metrics (rliable)", note, shown)
    paths = _plot(table, out, dpi, n, len(tasks), confidence)
    return "\n".join([md] + [f"  {x}" for x in notes] + [f"  wrote {', '.join(str(p) for p in paths)}"])


def _plot(table: pd.DataFrame, out: Path, dpi: int, n: int, tasks: int, confidence: float) -> list[Path]:
    metrics_ = list(table.metric.unique())
    colors = {"Latent": "tab:blue", "Latent+P": "tab:orange"}
    fig, axes = panel_grid(len(metrics_), height=1.4)
    points = [m for m in metrics_ if not m.startswith("P(")]
    lo = min(table[table.metric.isin(points)].ci_low.min() * 100, 0.0)
    hi = max(table[table.metric.isin(points)].ci_high.max() * 100, 1.0)
    for ax, m in zip(axes, metrics_, strict=True):
        d = table[table.metric == m].reset_index(drop=True)
        k = 1.0 if m.startswith("P(") else 100.0
        for i, r in d.iterrows():
            ax.plot([r.ci_low * k, r.ci_high * k], [i, i], lw=6, alpha=0.5, solid_capstyle="butt",
                    color=colors.get(r.setting, "tab:green"))
            ax.plot([r.estimate * k], [i], "k|", ms=12)
        ax.set_xlabel("probability" if k == 1.0 else "normalised score")
        if k == 100.0:  # IQM and optimality gap are on one scale: one x range for both
            pad = 0.05 * (hi - lo)
            ax.set_xlim(lo - pad, hi + pad)
        else:
            ax.set_xlim(-0.03, 1.03)
        ax.set_yticks(range(len(d)), d.setting)
        ax.set_ylim(-0.7, len(d) - 0.3)
        ax.set_title(m)
    fig.tight_layout()
    handles = [Line2D([], [], color="k", marker="|", ms=8, lw=0, label="point estimate"),
               Line2D([], [], color="0.5", lw=6, alpha=0.5,
                      label=f"{confidence:.0%} CI (stratified bootstrap over {tasks} tasks x {n} seeds)")]
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, frameon=False)
    caption = (f"Aggregate metrics over {tasks} tasks, {n} seeds each (rliable): point estimate (tick) and "
               f"{confidence:.0%} stratified bootstrap confidence interval (bar).")
    return save_figure(fig, out, "aggregate", dpi, caption)
