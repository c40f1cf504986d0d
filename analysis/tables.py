"""`tables`: the appendix's Tables 2-5 with this run set's Latent and Latent+P beside the paper's numbers, the
runs' own behaviour-cloning baseline ("BC (ours)": the CVAE decoder at z = 0) and the data's behaviour return,
and the check of the paper's own tables against each other."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from analysis import paper
from analysis.common import (
    NothingUsable,
    choice_note,
    choose_configs,
    included_frame,
    seed_stats,
    write_table,
)
from analysis.runs import RunRecord

# Which of our numbers each table shows, and the matching baseline and behaviour columns.
VALUE = {"table2": "return", "table3": "normalized_score", "table4": "return", "table5": "normalized_score"}
BASELINE = {"return": "baseline_return", "normalized_score": "baseline_score"}
BEHAVIOUR = {"return": "behaviour_return", "normalized_score": "behaviour_score"}
_LOCOMOTION = ("hopper", "halfcheetah", "walker2d")
NAN = float("nan")
NOTE = ("Cells: mean ± sample sd over seeds (n seeds), the configuration's settings and its id (settings "
        "digest / data fingerprint, 8 characters each); where a line has several configurations, the one "
        "with the best mean among those with the most seeds ('best of N with n seeds'; tableN_configs lists "
        "them all). BC (ours): the run's CVAE decoder alone at z = 0, evaluated on the policy's episodes, "
        "mean ± sd over the seeds of the Latent cell's configuration (Latent+P's where there is no Latent "
        "cell). behaviour (data): the data file's own behaviour return, where the file records it.")


def _table_of(row: str) -> tuple[str, str]:
    """(return table, score table) a paper row belongs to; rows not in the paper go by environment."""
    if row in paper.load("table2").index or row.startswith(_LOCOMOTION):
        return "table2", "table3"
    return "table4", "table5"


def _fmt(x: float | None) -> str:
    return "" if x is None or math.isnan(x) else f"{x:.1f}"


def _mine(table: str, df: pd.DataFrame) -> pd.DataFrame:
    ret_table = (table if table in paper.RETURN_TABLES
                 else {v: k for k, v in paper.RETURN_TABLES.items()}[table])
    if df.empty:
        return df
    return df[[_table_of(r)[0] == ret_table for r in df["paper_row"]]]


def _reference(runs: pd.DataFrame, value: str) -> tuple[dict, str, float]:
    """The line's BC (ours) and behaviour (data) from the runs of the line's Latent cell (or Latent+P's)."""
    for setting in paper.OURS_COLUMNS:
        r = runs[runs.setting == setting]
        if len(r):
            break
    else:
        return {"mean": NAN, "std": NAN, "n": 0, "config": ""}, "", NAN
    base = r[BASELINE[value]].dropna()
    stats = {"mean": base.mean() if len(base) else NAN, "std": base.std() if len(base) > 1 else NAN,
             "n": len(base), "config": r["config_id"].iloc[0]}
    cell = "" if not len(base) else f"{stats['mean']:.1f}" \
        + (f" ± {stats['std']:.1f}" if len(base) > 1 else "") + f" (n={len(base)})"
    behaviour = r[BEHAVIOUR[value]].dropna()
    return stats, cell, float(behaviour.iloc[0]) if len(behaviour) else NAN


def _cell(s: pd.Series) -> str:
    n = int(s["n"])
    why = choice_note(n, int(s["candidates"]), int(s["fewer_seeds"]))
    return (f"{s['mean']:.1f}" + (f" ± {s['std']:.1f}" if n > 1 else "")
            + f" (n={n}; {s['config']}; {s['config_id']}" + (f"; {why})" if why else ")"))


def build(table: str, df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(numbers, display) for one table from runs already reduced to one configuration per (paper row,
    dataset, setting). One line per paper row and dataset name: data under another name that maps to the
    same row (e.g. hopper-medium-local) gets its own line, compared with the same paper numbers, and is
    never pooled with D4RL's file. Runs on datasets the paper has no row for are added at the end."""
    ref, value = paper.load(table), VALUE[table]
    mine = _mine(table, df)
    by = ["paper_row", "dataset", "setting", "configuration", "config_id", "config", "configs_seen",
          "candidates", "fewer_seeds"]
    stats = seed_stats(mine, value, by) if not mine.empty else pd.DataFrame(columns=by + ["mean", "std", "n"])
    lines = [(row, ds) for row in ref.index
             for ds in (sorted(set(stats.loc[stats.paper_row == row, "dataset"])) or [""])]
    lines += sorted({(r, d) for r, d in zip(stats.paper_row, stats.dataset, strict=True)
                     if r not in ref.index})
    baselines = paper.baselines(table)
    numbers, display = [], []
    for row, ds in lines:
        num, show = {"dataset": row, "data": ds}, {"dataset": row, "data": ds}
        bc, bc_cell, behaviour = _reference(mine[mine.dataset == ds] if ds else mine.iloc[0:0], value)
        ours_bc = {"ours BC mean": bc["mean"], "ours BC std": bc["std"], "ours BC n": bc["n"],
                   "ours BC config": bc["config"], "data behaviour": behaviour}
        if "BC" not in baselines:  # Tables 2-3 print no BC column: ours go first
            num.update(ours_bc)
            show.update({"BC (ours)": bc_cell, "behaviour (data)": _fmt(behaviour)})
        for col in baselines:
            num[f"paper {col}"] = ref.at[row, col] if row in ref.index else NAN
            show[col] = _fmt(num[f"paper {col}"])
            if col == "BC":
                num.update(ours_bc)
                show.update({"BC (ours)": bc_cell, "behaviour (data)": _fmt(behaviour)})
        for setting in paper.OURS_COLUMNS:
            p = ref.at[row, setting] if (row in ref.index and setting in ref.columns) else NAN
            sel = stats[(stats.paper_row == row) & (stats.dataset == ds) & (stats.setting == setting)]
            s = sel.iloc[0] if len(sel) else None
            mean, std = (s["mean"], s["std"]) if s is not None else (NAN, NAN)
            n = int(s["n"]) if s is not None else 0
            num.update({f"paper {setting}": p, f"ours {setting} mean": mean, f"ours {setting} std": std,
                        f"ours {setting} n": n, f"ours {setting} config": s["config"] if n else "",
                        f"ours {setting} configuration": s["configuration"] if n else "",
                        f"ours {setting} configs_seen": int(s["configs_seen"]) if n else 0,
                        f"ours {setting} candidates": int(s["candidates"]) if n else 0,
                        f"{setting} - paper": mean - p})
            if setting in ref.columns:
                show[f"paper {setting}"] = _fmt(p)
            show[f"ours {setting}"] = _cell(s) if n else ""
            if setting in ref.columns:  # Tables 4-5 have no Latent+P of the paper's to compare with
                show[f"{setting} - paper"] = "" if math.isnan(mean - p) else f"{mean - p:+.1f}"
        numbers.append(num)
        display.append(show)
    return pd.DataFrame(numbers), pd.DataFrame(display)


def build_all_configs(table: str, df: pd.DataFrame, chosen: set[tuple]) -> pd.DataFrame:
    """Every configuration that was run, in long form, and whether the main table shows it."""
    mine = _mine(table, df)
    cols = ["paper_row", "dataset", "setting", "config_id", "config", "n", "seeds", "mean", "std", "paper",
            "difference", "shown", "configuration"]
    if mine.empty:
        return pd.DataFrame(columns=cols)
    key = ["paper_row", "dataset", "setting", "configuration", "config_id", "config"]
    stats = seed_stats(mine, VALUE[table], key)
    seeds = (mine.groupby(key)["seed"].apply(lambda s: " ".join(map(str, sorted(s)))).rename("seeds")
             .reset_index())
    stats = stats.merge(seeds, on=key)
    ref = paper.load(table)
    stats["paper"] = [ref.at[r, s] if (r in ref.index and s in ref.columns) else NAN
                      for r, s in zip(stats.paper_row, stats.setting, strict=True)]
    stats["difference"] = stats["mean"] - stats["paper"]
    stats["shown"] = [(r, d, s, c) in chosen for r, d, s, c in
                      zip(stats.paper_row, stats.dataset, stats.setting, stats.configuration, strict=True)]
    return stats[cols]


def run(runs: list[RunRecord], out: Path, header: str) -> str:
    frame = included_frame(runs)
    if frame.empty:
        raise NothingUsable("no counted run to put in a table")
    every, best = choose_configs(frame, "all"), choose_configs(frame, "best")
    chosen = set(zip(best.paper_row, best.dataset, best.setting, best.configuration, strict=True))
    texts = []
    for table in ("table2", "table3", "table4", "table5"):
        numbers, display = build(table, best)
        texts.append(write_table(numbers, out, table, paper.TITLES[table], f"{header}. {NOTE}", display))
        write_table(build_all_configs(table, every, chosen), out, f"{table}_configs",
                    paper.TITLES[table] + ": every configuration run", header)
    mism = paper.mismatch_frame(paper.check_consistency())
    # a check of the paper against itself, not a result: its tolerances are below a tenth, so two
    # decimals stay
    texts.append(write_table(mism, out, "paper_consistency",
                             "Cells of the paper's Table 3 (5) that do not follow from its Table 2 (4)",
                             "D4RL's formula with plas.data.scores' reference returns; tolerance: the "
                             "rounding of both printed numbers", mism.astype(str)))
    return "\n".join(texts)
