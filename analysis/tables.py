"""`tables`: the appendix's Tables 2-5 with this run set's Latent and Latent+P beside the paper's numbers,
and the check of the paper's own tables against each other."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from analysis import paper
from analysis.common import choose_configs, included_frame, seed_stats, write_table
from analysis.runs import RunRecord

# Which of our numbers each table shows.
VALUE = {"table2": "return", "table3": "normalized_score", "table4": "return", "table5": "normalized_score"}
_LOCOMOTION = ("hopper", "halfcheetah", "walker2d")


def _table_of(row: str) -> tuple[str, str]:
    """(return table, score table) a paper row belongs to; rows not in the paper go by environment."""
    if row in paper.load("table2").index or row.startswith(_LOCOMOTION):
        return "table2", "table3"
    return "table4", "table5"


NAN = float("nan")


def _fmt(x: float | None) -> str:
    return "" if x is None or math.isnan(x) else f"{x:.1f}"


def _mine(table: str, df: pd.DataFrame) -> pd.DataFrame:
    ret_table = table if table in paper.RETURN_TABLES else {v: k for k, v in paper.RETURN_TABLES.items()}[table]
    if df.empty:
        return df
    return df[[_table_of(r)[0] == ret_table for r in df["paper_row"]]]


def build(table: str, df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(numbers, display) for one table from runs already reduced to one configuration per (paper row,
    dataset, setting). One line per paper row and dataset name: data under another name that maps to the
    same row (e.g. hopper-medium-local) gets its own line, compared with the same paper numbers, and is
    never pooled with D4RL's file. Runs on datasets the paper has no row for are added at the end."""
    ref, value = paper.load(table), VALUE[table]
    mine = _mine(table, df)
    by = ["paper_row", "dataset", "setting", "config", "configs_seen"]
    stats = seed_stats(mine, value, by) if not mine.empty else pd.DataFrame(columns=by + ["mean", "std", "n"])
    lines = [(row, ds) for row in ref.index
             for ds in (sorted(set(stats.loc[stats.paper_row == row, "dataset"])) or [""])]
    lines += sorted({(r, d) for r, d in zip(stats.paper_row, stats.dataset, strict=True) if r not in ref.index})
    numbers, display = [], []
    for row, ds in lines:
        num, show = {"dataset": row, "data": ds}, {"dataset": row, "data": ds}
        for col in paper.baselines(table):
            num[f"paper {col}"] = ref.at[row, col] if row in ref.index else NAN
            show[col] = _fmt(num[f"paper {col}"])
        for setting in paper.OURS_COLUMNS:
            p = ref.at[row, setting] if (row in ref.index and setting in ref.columns) else NAN
            sel = stats[(stats.paper_row == row) & (stats.dataset == ds) & (stats.setting == setting)]
            s = sel.iloc[0] if len(sel) else None
            mean, std = (s["mean"], s["std"]) if s is not None else (NAN, NAN)
            n = int(s["n"]) if s is not None else 0
            num.update({f"paper {setting}": p, f"ours {setting} mean": mean, f"ours {setting} std": std,
                        f"ours {setting} n": n, f"ours {setting} config": s["config"] if n else "",
                        f"ours {setting} configs_seen": int(s["configs_seen"]) if n else 0,
                        f"{setting} - paper": mean - p})
            if setting in ref.columns:
                show[f"paper {setting}"] = _fmt(p)
            cell = ""
            if n:
                cell = f"{mean:.1f}" + (f" ± {std:.1f}" if n > 1 else "") + f" (n={n}; {s['config']}"
                cell += f"; best of {int(s['configs_seen'])})" if s["configs_seen"] > 1 else ")"
            show[f"ours {setting}"] = cell
            if setting in ref.columns:  # Tables 4-5 have no Latent+P of the paper's to compare with
                show[f"{setting} - paper"] = "" if math.isnan(mean - p) else f"{mean - p:+.1f}"
        numbers.append(num)
        display.append(show)
    return pd.DataFrame(numbers), pd.DataFrame(display)


def build_all_configs(table: str, df: pd.DataFrame) -> pd.DataFrame:
    """Every configuration that was run, in long form (the main table keeps the best one per line)."""
    mine = _mine(table, df)
    cols = ["paper_row", "dataset", "setting", "config", "mean", "std", "n", "paper", "difference"]
    if mine.empty:
        return pd.DataFrame(columns=cols)
    stats = seed_stats(mine, VALUE[table], ["paper_row", "dataset", "setting", "config"])
    ref = paper.load(table)
    stats["paper"] = [ref.at[r, s] if (r in ref.index and s in ref.columns) else NAN
                      for r, s in zip(stats.paper_row, stats.setting, strict=True)]
    stats["difference"] = stats["mean"] - stats["paper"]
    return stats[cols]


def run(runs: list[RunRecord], out: Path, header: str) -> str:
    every = choose_configs(included_frame(runs), "all")
    best = choose_configs(included_frame(runs), "best")
    texts = []
    for table in ("table2", "table3", "table4", "table5"):
        numbers, display = build(table, best)
        texts.append(write_table(numbers, out, table, paper.TITLES[table], header, display))
        write_table(build_all_configs(table, every), out, f"{table}_configs",
                    paper.TITLES[table] + ": every configuration run", header)
    mism = paper.mismatch_frame(paper.check_consistency())
    texts.append(write_table(mism, out, "paper_consistency",
                             "Cells of the paper's Table 3 (5) that do not follow from its Table 2 (4)",
                             "D4RL's formula with plas.data.scores' reference returns; tolerance: the rounding of "
                             "both printed numbers"))
    return "\n".join(texts)
