"""`sensitivity` (Figure 6), `ablation` (Figure 7) and `curves`: normalised score against a setting or the
training step, one panel per dataset, mean and sd over seeds, with the decoder baseline (BC (ours), z = 0) and
the data's behaviour return as labelled reference lines. No two configurations are ever averaged together."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.lines import Line2D

from analysis.common import NothingUsable, included_frame, panel_grid, save_figure, seed_stats
from analysis.runs import RunRecord, shown

# The paper's names for the swept settings (Figure 6's x axis is "max latent action", Figure 7's "max
# perturbation", with epsilon its symbol in the text).
AXIS = {"max_latent_action": "max latent action", "epsilon": r"max perturbation $\epsilon$"}
SYMBOL = {"max_latent_action": "max latent action", "epsilon": r"$\epsilon$"}
BASELINE = {"normalized_score": "baseline_score", "return": "baseline_return"}
BEHAVIOUR = {"normalized_score": "behaviour_score", "return": "behaviour_return"}


TITLE_CHARS = 30  # a panel title's line at most (a third of the page at 8 pt): longer data names are broken


def _panel_label(paper_row: str, dataset: str, chars: int = TITLE_CHARS) -> str:
    """The paper's row, and the data's own name below it where it differs, broken at a hyphen so that no line
    is wider than its panel (titles of neighbouring panels must not run into each other)."""
    if paper_row == dataset:
        return paper_row
    data = f"(data: {dataset})"
    if len(data) <= chars:
        return f"{paper_row}\n{data}"
    cut = max((i for i, c in enumerate(data[:chars]) if c == "-"), default=chars - 1)
    return f"{paper_row}\n{data[:cut + 1]}\n{data[cut + 1:]}"


def _value_column(df: pd.DataFrame) -> tuple[str, str]:
    """Normalised score where every run has one, else the average return (datasets without references)."""
    if len(df) and df["normalized_score"].notna().all():
        return "normalized_score", "normalised score"
    return "return", "average return"


def _seeds(ns) -> str:
    lo, hi = int(min(ns)), int(max(ns))
    return f"{lo} seed{'s' if hi != 1 else ''}" if lo == hi else f"{lo}-{hi} seeds"


MARKERS = ("o", "s", "^", "D", "v", "P")
DASHES = ("--", "-.", (0, (6, 2, 1, 2, 1, 2)), (0, (8, 3)))


def _unique_names(df: pd.DataFrame, key: str, name: pd.Series, ident: pd.Series) -> dict[str, str]:
    """A name per value of `key` (a family or configuration) that reads the same in every panel (the settings
    a person reads, e.g. '3000 steps'), with its id appended where two of them in one panel would read
    alike."""
    names = dict(zip(df[key], name, strict=True))
    ids = dict(zip(df[key], ident, strict=True))
    clash = set()
    for _, d in df.groupby("panel"):
        seen: dict[str, list[str]] = {}
        for k in d[key].unique():
            seen.setdefault(names[k], []).append(k)
        clash |= {k for ks in seen.values() if len(ks) > 1 for k in ks}
    return {k: f"{n} [{ids[k]}]" if k in clash else n for k, n in names.items()}


def _family_names(df: pd.DataFrame) -> tuple[dict[str, str], list[str]]:
    """Each family's name (its policy steps; the figure says which marker and dash is which) and the names in
    order, longest-trained first."""
    names = _unique_names(df, "family", df["policy_steps"].map(lambda v: f"{v} steps"),
                          df["family_id"].str.split("/").str[0])
    steps = dict(zip(df.family, df.policy_steps, strict=True))
    order = sorted(set(names.values()),
                   key=lambda n: (-max(steps[f] or 0 for f in names if names[f] == n), n))
    return names, order


BC_COLOUR, BEHAVIOUR_COLOUR = "black", "#8c564b"  # neither is in the lines' palette (seaborn "deep" blues..)


def behaviours(runs: list[RunRecord]) -> dict[str, tuple[list[float], list[float]]]:
    """Per dataset, the behaviour (return, normalised score) of each of its data's source files, as the runs'
    summaries record them: one for a single file, two for hopper-medium-expert-b (medium and expert)."""
    out = {}
    for r in runs:
        b = r.summary.get("data_behaviour") if r.included else None
        if isinstance(b, dict) and isinstance(b.get("returns"), list) and b["returns"]:
            scores = b.get("normalized_scores") if isinstance(b.get("normalized_scores"), list) else []
            out.setdefault(r.dataset, ([float(x) for x in b["returns"]],
                                       [float(x) for x in scores if x is not None]))
    return out


def reference_lines(ax, d: pd.DataFrame, value: str, names: dict[str, str], order: list[str],
                    behaviour: dict | None = None) -> None:
    """BC (ours) per family, black and dashed (one dash per family): the mean over seeds of the decoder
    baseline (one per (CVAE, seed): the runs of a family share their CVAE and so its evaluation); and the
    data's behaviour return, brown and dotted: one line per source file of the data (`behaviour`: from
    behaviours(); the frame's own column where not given)."""
    drawn = []
    for family, fam in d.groupby("family"):
        base = fam.dropna(subset=[BASELINE[value]]).drop_duplicates(["cvae_key", "seed"])[BASELINE[value]]
        if len(base):
            drawn.append(base.mean())
            ax.axhline(base.mean(), color=BC_COLOUR, ls=DASHES[order.index(names[family]) % len(DASHES)],
                       lw=1.1, zorder=1)
    levels = []
    if behaviour is not None:
        for ds in d.dataset.unique():
            rets, scores = behaviour.get(ds, ([], []))
            levels += scores if value == "normalized_score" else rets
    else:
        levels = list(d[BEHAVIOUR[value]].dropna().iloc[:1])
    for level in dict.fromkeys(levels):
        ax.axhline(level, color=BEHAVIOUR_COLOUR, ls=":", lw=1.6, zorder=1)
    # no reference line on the frame's edge, where the frame hides it: the y range gets a margin beyond it
    lo, hi = ax.get_ylim()
    refs = drawn + levels
    if refs:
        span = hi - lo
        top, bottom = max(refs), min(refs)
        ax.set_ylim(min(lo, bottom - 0.05 * span) if bottom <= lo + 0.04 * span else lo,
                    max(hi, top + 0.05 * span) if top >= hi - 0.04 * span else hi)


def _reference_handles(df: pd.DataFrame, value: str, order: list[str], behaviour: dict | None = None
                       ) -> list[Line2D]:
    base = "BC (ours): decoder at z = 0, mean over seeds"
    if df[BASELINE[value]].notna().any():
        handles = [Line2D([], [], color=BC_COLOUR, ls=DASHES[i % len(DASHES)], lw=1.1,
                          label=base + (f", {n}" if len(order) > 1 else "")) for i, n in enumerate(order)]
    else:
        handles = []
    several = behaviour is not None and any(len(behaviour.get(ds, ([], []))[0]) > 1 for ds in df.dataset)
    if df[BEHAVIOUR[value]].notna().any() or (behaviour and any(ds in behaviour for ds in df.dataset)):
        handles.append(Line2D([], [], color=BEHAVIOUR_COLOUR, ls=":", lw=1.6,
                              label="behaviour of the data" + (" (one line per source file)" if several
                                                               else "")))
    return handles


def scale(runs: list[RunRecord], df: pd.DataFrame) -> str:
    """What the figure's runs are: policy and CVAE steps, episodes per evaluation (and their interval), seeds;
    a range where the runs differ."""
    def span(values, unit: str) -> str:
        vs = sorted({int(v) for v in values if v is not None})
        return "" if not vs else (f"{vs[0]:,}" if len(vs) == 1 else f"{vs[0]:,}-{vs[-1]:,}") + f" {unit}"

    counted = [r for r in runs if r.included]
    every = [int(e.step.diff().dropna().iloc[0]) for e in (r.evals for r in counted)
             if e is not None and len(e) > 1]
    episodes = [int(e.episodes.iloc[-1]) for e in (r.evals for r in counted)
                if e is not None and "episodes" in e and len(e)]
    seeds = df.groupby("configuration").seed.nunique()
    parts = [span([r.policy_steps for r in counted], "policy steps"),
             span([r.summary.get("cvae_steps") for r in counted], "CVAE steps"),
             span(episodes, "episodes per evaluation") + (f" every {span(every, 'steps')}" if every else ""),
             _seeds(seeds)]
    return ", ".join(p for p in parts if p)


def _figure_legend(fig, handles: list[Line2D], title: str, ncol: int) -> None:
    """One legend for the whole figure, below the panels (a legend inside a column-width panel hides it)."""
    fig.tight_layout()
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0),
               ncol=max(1, min(ncol, len(handles))), frameon=False, title=title)


def setting_figure(runs: list[RunRecord], out: Path, x: str, fixed: str, name: str, header: str,
                   dpi: int) -> str:
    """Score vs the setting `x` (max_latent_action or epsilon). A line joins the configurations of one family
    (equal in every setting but the swept ones) at one value of `fixed`: a debug run and a real run at the
    same x are two lines (two markers), never one mean. Colours: the values of `fixed`, the same in every
    panel."""
    df = included_frame(runs)
    if df.empty:
        raise NothingUsable(f"no counted run to plot in {name}")
    value, ylabel = _value_column(df)
    one = df.dataset.nunique() == 1
    df["panel"] = [_panel_label(r, d, 2 * TITLE_CHARS if one else TITLE_CHARS)
                   for r, d in zip(df.paper_row, df.dataset, strict=True)]
    df[fixed] = df[fixed].astype(float)
    names, order = _family_names(df)
    df["family_name"] = df.family.map(names)
    stats = seed_stats(df, value, ["panel", "paper_row", "dataset", "family", "family_name", "configuration",
                                   "config_id", "config", x, fixed])
    stats.to_csv(out / f"{name}.csv", index=False)
    df.drop(columns=["panel"]).to_csv(out / f"{name}_runs.csv", index=False)
    panels, xs, values = sorted(df.panel.unique()), sorted(df[x].unique()), sorted(df[fixed].unique())
    colours = dict(zip(values, sns.color_palette("deep", len(values)), strict=True))
    # each panel on its own y range (a shared one flattens the low datasets); one panel: a canvas of its own
    # size, not a third of a page beside an empty two thirds
    fig, axes = panel_grid(len(panels), height=2.8 if len(panels) == 1 else 2.0,
                           width=3.6 if len(panels) == 1 else None)
    bh = behaviours(runs)
    for ax, panel in zip(axes, panels, strict=True):
        d, s = df[df.panel == panel], stats[stats.panel == panel]
        lines = sorted({(order.index(names[f]), f, v) for f, v in zip(s.family, s[fixed], strict=True)})
        for i, (rank, family, v) in enumerate(lines):
            shift = (i - (len(lines) - 1) / 2) * 0.5 / len(lines)  # side by side at one x, within 0.5 of it
            ls = s[(s.family == family) & (s[fixed] == v)].sort_values(x)
            ax.errorbar([xs.index(u) + shift for u in ls[x]], ls["mean"], yerr=ls["std"].fillna(0.0),
                        color=colours[v], lw=1.2, marker=MARKERS[rank % len(MARKERS)], ms=3, capsize=2,
                        zorder=3)
            pts = d[(d.family == family) & (d[fixed] == v)]
            ax.scatter([xs.index(u) + shift for u in pts[x]], pts[value], s=6, color=colours[v], alpha=0.45,
                       lw=0, zorder=2)
        reference_lines(ax, d, value, names, order, bh)
        ax.set_xticks(range(len(xs)), [f"{u:g}" for u in xs])
        ax.set_title(panel)
        ax.set_xlabel(f"{AXIS[x]}\n(categorical: the values run, equally spaced)")
        ax.set_ylabel(ylabel)
    handles = [Line2D([], [], color=colours[v], marker="o", ms=3, lw=1.2, label=f"{SYMBOL[fixed]} = {v:g}")
               for v in values]
    if len(order) > 1:
        handles += [Line2D([], [], color="0.4", marker=MARKERS[i % len(MARKERS)], ms=3, lw=0, label=n)
                    for i, n in enumerate(order)]
    handles += _reference_handles(df, value, order, bh)
    title = (f"mean ± sd over {_seeds(stats['n'])} (dots: single seeds)" if stats["n"].max() > 1
             else "one seed per point (no sd)")
    runs_scale = scale(runs, df)
    fig.suptitle(textwrap.fill(runs_scale, 60) if len(panels) == 1 else runs_scale, y=1.0)
    _figure_legend(fig, handles, title, 1 if len(panels) == 1 else 3)
    caption = (f"{ylabel.capitalize()} against the {AXIS[x]} (a categorical axis: the values run, equally "
               f"spaced); {header[0].lower() + header[1:]}; {runs_scale}. Points: mean ± sample sd over "
               f"{_seeds(stats['n'])}, dots: single seeds; black dashed: BC (ours), the CVAE decoder alone "
               "at z = 0, mean over seeds; brown dotted: the data's behaviour return (one line per source "
               "file of the data).")
    paths = save_figure(fig, out, name, dpi, caption)
    return (f"{name}: {len(df)} runs in {df.configuration.nunique()} configurations, {len(panels)} panels; "
            f"wrote {', '.join(str(p) for p in paths)}, {out / (name + '.csv')}")


def curves(runs: list[RunRecord], out: Path, dpi: int) -> str:
    """Normalised score vs policy step from each run's eval.csv; one panel per dataset, one line per
    configuration (mean and sd over its seeds), BC (ours) and the data's behaviour as reference lines."""
    frame = included_frame(runs).set_index("path")
    rows = []
    for r in runs:
        if not r.included or r.evals is None or r.evals.empty:
            continue
        info = frame.loc[shown(r.path)].to_dict()
        for step, ret, score in zip(r.evals["step"], r.evals["return_mean"], r.evals["normalized_score"],
                                    strict=True):
            rows.append({**info, "path": shown(r.path), "step": int(step), "return": ret,
                         "normalized_score": None if pd.isna(score) else score})
    df = pd.DataFrame(rows)
    if df.empty:
        raise NothingUsable("no counted run with an eval.csv to draw learning curves from")
    value, ylabel = _value_column(df)
    one = df.dataset.nunique() == 1
    df["panel"] = [_panel_label(r, d, 2 * TITLE_CHARS if one else TITLE_CHARS)
                   for r, d in zip(df.paper_row, df.dataset, strict=True)]
    lines = _unique_names(df, "configuration", df.setting + ", " + df.config,
                          df.config_id.str.split("/").str[0])
    df["line"] = df.configuration.map(lines)
    families, order = _family_names(df)
    df.drop(columns=["panel"]).to_csv(out / "curves.csv", index=False)
    stats = seed_stats(df, value, ["paper_row", "dataset", "configuration", "line", "step"])
    stats.to_csv(out / "curves_mean.csv", index=False)
    labels = sorted(df.line.unique())
    colours = dict(zip(labels, sns.color_palette("deep", len(labels)), strict=True))
    panels = sorted(df.panel.unique())
    # each dataset on its own y range; one panel: a canvas of its own size
    fig, axes = panel_grid(len(panels), height=2.8 if one else 2.4, width=3.6 if one else None)
    bh = behaviours(runs)
    for ax, panel in zip(axes, panels, strict=True):
        d = df[df.panel == panel]
        for line, g in d.groupby("line"):
            s = seed_stats(g, value, ["step"]).sort_values("step")
            ax.plot(s["step"], s["mean"], color=colours[line], lw=1.2)
            if g.seed.nunique() > 1:
                # mean ± sd, clipped to the lowest and highest seed at that step: the band never shows a score
                # that no run reached (a normal band around a skewed 3-seed spread goes below any attainable)
                sd = s["std"].fillna(0.0).to_numpy()
                span = g.groupby("step")[value].agg(["min", "max"]).loc[s["step"]]
                lo = np.maximum(s["mean"].to_numpy() - sd, span["min"].to_numpy())
                hi = np.minimum(s["mean"].to_numpy() + sd, span["max"].to_numpy())
                ax.fill_between(s["step"], lo, hi, color=colours[line], alpha=0.2, lw=0)
        reference_lines(ax, d, value, families, order, bh)
        ax.set_title(panel)
        ax.set_xlabel("policy step")
        ax.set_ylabel(ylabel)
    seeds = df.groupby("configuration").seed.nunique()
    handles = [Line2D([], [], color=colours[n], lw=1.2, label=n) for n in labels]
    title = (f"line: mean, band: ± sd over {_seeds(seeds)} of one configuration (within the seeds' range)"
             if seeds.max() > 1
             else "line: one seed per configuration (no band)")
    runs_scale = scale(runs, df.drop_duplicates("path"))
    fig.suptitle(textwrap.fill(runs_scale, 60) if one else runs_scale, y=1.0)
    _figure_legend(fig, handles + _reference_handles(df, value, order, bh), title, 1 if one else 2)
    caption = (f"Learning curves: {ylabel} at every evaluation of each counted run; {runs_scale}; each "
               f"panel on its own y range. Line: mean over the {_seeds(seeds)} of one configuration, band: ± "
               "sample sd over them, clipped to the lowest and highest seed at that step; black dashed: BC "
               "(ours), the CVAE decoder alone at z = 0, mean over seeds; brown dotted: the data's behaviour "
               "return (one line per source file of the data).")
    paths = save_figure(fig, out, "curves", dpi, caption)
    return (f"curves: {df.path.nunique()} runs in {df.configuration.nunique()} configurations, "
            f"{len(panels)} panels; wrote {', '.join(str(p) for p in paths)}, {out / 'curves.csv'}")
