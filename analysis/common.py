"""What the commands share: the included runs as one frame, choosing one configuration per (dataset,
setting), and writing tables (Markdown, CSV, LaTeX) and figures (PNG, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, never a window: the commands run on headless machines

import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from analysis.runs import RunRecord, paper_row  # noqa: E402

KEYS = ["paper_row", "dataset", "setting"]


def included_frame(runs: list[RunRecord]) -> pd.DataFrame:
    """One row per counted run: where it belongs (paper row, dataset, setting, configuration) and its numbers."""
    rows = [{"paper_row": paper_row(r.dataset), "dataset": r.dataset, "setting": r.setting, "seed": r.seed,
             "max_latent_action": r.mla, "epsilon": r.epsilon, "return": r.ret, "normalized_score": r.score,
             "path": str(r.path)} for r in runs if r.included]
    return pd.DataFrame(rows, columns=["paper_row", "dataset", "setting", "seed", "max_latent_action",
                                       "epsilon", "return", "normalized_score", "path"])


def config_label(mla: float, eps: float) -> str:
    return f"mla={mla:g}" + (f", eps={eps:g}" if eps else "")


def choose_configs(df: pd.DataFrame, pick: str) -> pd.DataFrame:
    """Keep, per (paper row, dataset, setting), one configuration (max latent action, epsilon): with
    pick='best' the one with the highest mean normalised score (mean return where there is none), as the
    paper's Table 4 reports the best of its searched values; with pick='all' every configuration stays.
    Adds 'config' (its label) and 'configs_seen' (how many configurations there were to pick from)."""
    if df.empty:
        return df.assign(config=pd.Series(dtype=str), configs_seen=pd.Series(dtype=int))
    df = df.copy()
    df["config"] = [config_label(m, e) for m, e in zip(df["max_latent_action"], df["epsilon"], strict=True)]
    df["configs_seen"] = df.groupby(KEYS)["config"].transform("nunique")
    if pick == "all":
        return df
    crit = df["normalized_score"].where(df["normalized_score"].notna(), df["return"])
    means = df.assign(_c=crit).groupby(KEYS + ["config"])["_c"].mean().reset_index()
    best = means.sort_values("_c", ascending=False).drop_duplicates(KEYS)[KEYS + ["config"]]
    return df.merge(best, on=KEYS + ["config"])


def seed_stats(df: pd.DataFrame, value: str, by: list[str]) -> pd.DataFrame:
    """Mean, sample standard deviation (ddof 1; empty for one seed) and count over seeds."""
    g = df.dropna(subset=[value]).groupby(by, dropna=False)[value]
    return g.agg(mean="mean", std="std", n="count").reset_index()


def write_table(df: pd.DataFrame, out: Path, name: str, title: str, note: str = "",
                display: pd.DataFrame | None = None) -> str:
    """name.csv holds the numbers (df); name.md and name.tex show `display` (formatted text; df when None).
    Returns the Markdown text."""
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / f"{name}.csv", index=False)
    shown = (df if display is None else display).fillna("")
    md = f"### {title}\n\n" + (f"{note}\n\n" if note else "") + shown.astype(str).to_markdown(index=False, disable_numparse=True) + "\n"
    (out / f"{name}.md").write_text(md)
    latex = shown.astype(str).map(_latex_escape)
    latex.columns = [_latex_escape(str(c)) for c in latex.columns]
    tex = latex.style.hide(axis="index").to_latex(column_format="l" * len(latex.columns), hrules=True,
                                                  caption=_latex_escape(title))
    (out / f"{name}.tex").write_text(tex)
    return md


def _latex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#")):
        text = text.replace(a, b)
    return text.replace("±", r"$\pm$")


def save_figure(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
