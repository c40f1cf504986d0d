"""What the commands share: the counted runs as one frame, choosing one configuration per (dataset, setting),
writing tables (Markdown, CSV, LaTeX) and figures (PNG, PDF, SVG; Agg backend), and publishing a command's
files so that none of an earlier invocation is left beside them."""

from __future__ import annotations

import errno
import os
import re
import shutil
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, never a window: the commands run on headless machines

import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from analysis.runs import RunRecord, paper_row, short_id, shown  # noqa: E402

KEYS = ["paper_row", "dataset", "setting"]
FORMATS = ("png", "pdf", "svg")
# Sizes for a figure printed at its own size in a 7-inch-wide appendix column: 8 pt text, 7 pt ticks
# and legends; PDF fonts as TrueType (Type 3 fonts are refused by some publishers) and SVG text left
# as text (editable).
PAGE_WIDTH = 6.9
plt.rcParams.update({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "xtick.labelsize": 7,
                     "ytick.labelsize": 7, "legend.fontsize": 7, "legend.title_fontsize": 7,
                     "figure.titlesize": 8, "pdf.fonttype": 42, "svg.fonttype": "none"})


class NothingUsable(Exception):
    """The inputs hold no run the command can use; the message is the one line the command exits with."""


def config_label(mla: float, eps: float, steps: int | None = None) -> str:
    """A configuration's settings as a person reads them (its id says which one it is exactly)."""
    return (f"mla={mla:g}" + (f", eps={eps:g}" if eps else "")
            + (f", {steps} steps" if isinstance(steps, int) else ""))


def included_frame(runs: list[RunRecord]) -> pd.DataFrame:
    """One row per counted run: where it belongs (paper row, dataset, setting, configuration, family), its
    numbers, its decoder baseline and its data's behaviour return."""
    rows = [{"paper_row": paper_row(r.dataset), "dataset": r.dataset, "setting": r.setting, "seed": r.seed,
             "max_latent_action": r.mla, "epsilon": r.epsilon, "policy_steps": r.policy_steps,
             "return": r.ret, "normalized_score": r.score, "configuration": r.configuration,
             "config_id": r.config_id, "config": config_label(r.mla, r.epsilon, r.policy_steps),
             "family": r.family_key, "family_id": short_id(r.family) if r.family else r.config_id,
             "cvae_key": r.summary.get("cvae_key"), "baseline_return": r.baseline[0],
             "baseline_score": r.baseline[1], "behaviour_return": r.behaviour[0],
             "behaviour_score": r.behaviour[1], "path": shown(r.path)} for r in runs if r.included]
    cols = ["paper_row", "dataset", "setting", "seed", "max_latent_action", "epsilon", "policy_steps",
            "return", "normalized_score", "configuration", "config_id", "config", "family", "family_id",
            "cvae_key", "baseline_return", "baseline_score", "behaviour_return", "behaviour_score", "path"]
    return pd.DataFrame(rows, columns=cols)


def choose_configs(df: pd.DataFrame, pick: str) -> pd.DataFrame:
    """Keep, per (paper row, dataset, setting), one configuration: with pick='best' the one with the highest
    mean normalised score (mean return where there is none) among the configurations with the most seeds, as
    the paper's Table 4 reports the best of its searched values (a one-seed trial never beats a three-seed
    configuration by luck); with pick='all' every configuration stays. Adds 'configs_seen' (configurations on
    the line), 'candidates' (those with the most seeds, among which the best was picked) and 'fewer_seeds'."""
    df = df.copy()
    if df.empty:
        return df.assign(configs_seen=pd.Series(dtype=int), candidates=pd.Series(dtype=int),
                         fewer_seeds=pd.Series(dtype=int))
    df["configs_seen"] = df.groupby(KEYS)["configuration"].transform("nunique")
    if pick == "all":
        return df
    crit = df["normalized_score"].where(df["normalized_score"].notna(), df["return"])
    per = (df.assign(_c=crit).groupby(KEYS + ["configuration"])
           .agg(n=("seed", "nunique"), c=("_c", "mean")).reset_index())
    per["most"] = per.groupby(KEYS)["n"].transform("max")
    per["fewer_seeds"] = (per["n"] < per["most"]).groupby([per[k] for k in KEYS]).transform("sum")
    cands = per[per["n"] == per["most"]].copy()
    cands["candidates"] = cands.groupby(KEYS)["configuration"].transform("size")
    best = cands.sort_values(["c", "configuration"], ascending=[False, True]).drop_duplicates(KEYS)
    return df.merge(best[KEYS + ["configuration", "candidates", "fewer_seeds"]], on=KEYS + ["configuration"])


def choice_note(n: int, candidates: int, fewer: int) -> str:
    """Why a cell shows the configuration it shows: the best of N with n seeds, and how many were not
    compared."""
    seeds = f"{n} seed{'s' if n != 1 else ''}"
    why = (f"best of {candidates} with {seeds}" if candidates > 1
           else (f"the only one with {seeds}" if fewer else ""))
    if fewer:
        why += f"; {fewer} with fewer seeds not compared"
    return why


def seed_stats(df: pd.DataFrame, value: str, by: list[str]) -> pd.DataFrame:
    """Mean, sample standard deviation (ddof 1; empty for one seed) and count over seeds."""
    g = df.dropna(subset=[value]).groupby(by, dropna=False)[value]
    return g.agg(mean="mean", std="std", n="count").reset_index()


def one_decimal(df: pd.DataFrame) -> pd.DataFrame:
    """The frame as text with every float rounded to one decimal (the tables' display)."""
    return df.map(lambda v: "" if v is None or (isinstance(v, float) and v != v) else
                  f"{v:.1f}" if isinstance(v, float) else str(v))


def write_table(df: pd.DataFrame, out: Path, name: str, title: str, note: str = "",
                display: pd.DataFrame | None = None) -> str:
    """name.csv holds the numbers (df, unrounded); name.md and name.tex show `display` (formatted text; df
    with one decimal when None). Returns the Markdown text."""
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / f"{name}.csv", index=False)
    shown = (one_decimal(df) if display is None else display).fillna("")
    md = (f"### {title}\n\n" + (f"{note}\n\n" if note else "")
          + shown.astype(str).to_markdown(index=False, disable_numparse=True) + "\n")
    (out / f"{name}.md").write_text(md)
    latex = shown.astype(str).map(_latex_escape)
    latex.columns = [_latex_escape(str(c)) for c in latex.columns]
    caption = _latex_escape(re.sub(r"^(Table|Figure) \d+: ", "", title))  # LaTeX numbers its own tables
    tex = latex.style.hide(axis="index").to_latex(column_format="l" * len(latex.columns), hrules=True,
                                                  caption=caption)
    (out / f"{name}.tex").write_text(tex)
    return md


def _latex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#")):
        text = text.replace(a, b)
    return text.replace("±", r"$\pm$")


def panel_grid(n: int, height: float = 2.0, most: int = 3, width: float | None = None, **kw
               ) -> tuple[plt.Figure, list]:
    """A figure of n panels, at most `most` per row, PAGE_WIDTH wide (or less for fewer panels; `width`
    inches where given); the axes in reading order, unused ones hidden."""
    cols = max(1, min(n, most))
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width or PAGE_WIDTH * cols / most, height * rows),
                             squeeze=False, **kw)
    flat = list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def save_figure(fig: plt.Figure, out: Path, name: str, dpi: int, caption: str = "") -> list[Path]:
    """name.png (at `dpi`), name.pdf and name.svg; the caption (what the figure shows, how many seeds, what
    the bands are) goes to name_caption.txt, not into the figure: an appendix sets its own caption."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.{fmt}" for fmt in FORMATS]
    for p in paths:
        fig.savefig(p, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    if caption:
        (out / f"{name}_caption.txt").write_text(caption + "\n")
    return paths


class Outputs:
    """A command's files: written into a fresh folder beside `out` and moved into `out` only once all of them
    exist, after deleting what an earlier invocation of the same command left there (the names matching
    `owned`); a command that fails leaves `out` as it was. Other files in `out` are never touched."""

    def __init__(self, out: Path, owned: tuple[str, ...]):
        self.out, self.owned = Path(out), owned
        self.dir: Path | None = None

    def __enter__(self) -> Outputs:
        for place in (self.out, *self.out.parents):  # found before the work, not when publishing it
            if place.exists():
                if not place.is_dir():
                    raise NotADirectoryError(errno.ENOTDIR, f"'{place}' is a file, not a folder", str(place))
                break
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.dir = Path(tempfile.mkdtemp(prefix=f".{self.out.name}-new-", dir=self.out.parent))
        return self

    def publish(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        for pattern in self.owned:
            for old in self.out.glob(pattern):
                if old.is_file():
                    old.unlink()
        for new in sorted(self.dir.iterdir()):
            os.replace(new, self.out / new.name)

    def __exit__(self, *exc) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
