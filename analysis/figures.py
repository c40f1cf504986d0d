"""`sensitivity` (Figure 6), `ablation` (Figure 7) and `curves`: normalised score against a setting or the
training step, one panel per dataset, mean and spread over seeds."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import seaborn as sns

from analysis.common import config_label, included_frame, plt, save_figure, seed_stats
from analysis.runs import RunRecord, paper_row


def _panel_label(paper_row: str, dataset: str) -> str:
    return paper_row if paper_row == dataset else f"{paper_row}\n(data: {dataset})"


def _grid(n: int) -> tuple[int, int]:
    cols = min(n, 4)
    return math.ceil(n / cols), cols


def _value_column(df: pd.DataFrame) -> tuple[str, str]:
    """Normalised score where every run has one, else the average return (datasets without references)."""
    if len(df) and df["normalized_score"].notna().all():
        return "normalized_score", "normalised score"
    return "return", "average return"


def setting_figure(runs: list[RunRecord], out: Path, x: str, fixed: str, name: str, title: str,
                   header: str) -> str:
    """Score vs the setting `x` (max_latent_action or epsilon); one line per value of the other setting
    (`fixed`) when the runs hold several, so that no two configurations are averaged together."""
    df = included_frame(runs)
    if df.empty:
        return f"{name}: no completed runs with evaluations: nothing to plot"
    value, ylabel = _value_column(df)
    df["panel"] = [_panel_label(r, d) for r, d in zip(df.paper_row, df.dataset, strict=True)]
    df[fixed] = df[fixed].astype(float)
    stats = seed_stats(df, value, ["panel", "paper_row", "dataset", x, fixed])
    stats.to_csv(out / f"{name}.csv", index=False)
    df.drop(columns=["panel"]).to_csv(out / f"{name}_runs.csv", index=False)
    panels = sorted(df.panel.unique())
    rows, cols = _grid(len(panels))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
    hue = fixed if df[fixed].nunique() > 1 else None
    order = sorted(df[x].unique())
    for ax, panel in zip(axes.flat, panels, strict=False):
        d = df[df.panel == panel]
        # Categorical x positions: the paper's values (0, 0.01, ..., 0.5 or 0.5, 1, 2, 3) are unevenly spaced.
        n_hue = df[fixed].nunique()
        # pointplot's dodge is the total spread; stripplot's is 0.8 split in n_hue: these agree
        sns.pointplot(data=d, x=x, y=value, hue=hue, order=order, errorbar="sd", capsize=0.15, ax=ax,
                      linewidth=1.2, markersize=4, dodge=(0.8 - 0.8 / n_hue) if hue else False,
                      palette="deep" if hue else None)
        sns.stripplot(data=d, x=x, y=value, hue=hue, order=order, alpha=0.4, size=3, ax=ax, jitter=0.05,
                      dodge=bool(hue), legend=False, palette="deep" if hue else None,
                      color=None if hue else "grey")
        ax.set_title(panel, fontsize=9)
        ax.set_xlabel({"max_latent_action": "max latent action", "epsilon": "max perturbation"}[x])
        ax.set_ylabel(ylabel)
        if hue and ax.get_legend():
            ax.legend(title=fixed, fontsize=7, title_fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"{title}\n{header} (points: seeds; bars: mean +- sd)", fontsize=9)
    fig.tight_layout()
    path = save_figure(fig, out / f"{name}.png")
    return f"{name}: {len(df)} runs in {len(panels)} panels; wrote {path}, {out / (name + '.csv')}"


def curves(runs: list[RunRecord], out: Path) -> str:
    """Normalised score vs policy step from each run's eval.csv; one panel per dataset, one line per
    setting and configuration, mean and sd over seeds."""
    rows = []
    for r in runs:
        if not r.included or r.evals is None or r.evals.empty:
            continue
        e = r.evals
        label = f"{r.setting} ({config_label(r.mla, r.epsilon)})"
        for step, ret, score in zip(e["step"], e["return_mean"], e.get("normalized_score", [None] * len(e)),
                                    strict=True):
            rows.append({"paper_row": paper_row(r.dataset), "dataset": r.dataset, "setting": label,
                         "seed": r.seed, "step": int(step), "return": ret,
                         "normalized_score": None if pd.isna(score) else score, "path": str(r.path)})
    df = pd.DataFrame(rows)
    if df.empty:
        return "curves: no completed runs with eval.csv: nothing to plot"
    value, ylabel = _value_column(df)
    df.to_csv(out / "curves.csv", index=False)
    seed_stats(df, value, ["paper_row", "dataset", "setting", "step"]).to_csv(out / "curves_mean.csv", index=False)
    df["panel"] = [_panel_label(r, d) for r, d in zip(df.paper_row, df.dataset, strict=True)]
    panels = sorted(df.panel.unique())
    nrows, ncols = _grid(len(panels))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.8 * ncols, 3.0 * nrows), squeeze=False)
    for ax, panel in zip(axes.flat, panels, strict=False):
        sns.lineplot(data=df[df.panel == panel], x="step", y=value, hue="setting", errorbar="sd", ax=ax,
                     hue_order=sorted(df.setting.unique()),
                     palette="deep", linewidth=1.2)
        ax.set_title(panel, fontsize=9)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    fig.suptitle("Learning curves: every evaluation of each counted run (band: sd over seeds)", fontsize=9)
    fig.tight_layout()
    path = save_figure(fig, out / "curves.png")
    return f"curves: {df.path.nunique()} runs in {len(panels)} panels; wrote {path}, {out / 'curves.csv'}"
