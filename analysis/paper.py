"""The paper's Tables 2-5 (shipped as CSV beside this file) and the check that the normalised-score tables
follow from the return tables by D4RL's formula with plas.data.scores' reference returns."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from plas.data.scores import reference_scores

DATA_DIR = Path(__file__).resolve().parent
# Table 3 is Table 2 normalised, Table 5 is Table 4 normalised.
RETURN_TABLES = {"table2": "table3", "table4": "table5"}
TITLES = {
    "table2": "Table 2: D4RL MuJoCo datasets, average return",
    "table3": "Table 3: D4RL MuJoCo datasets, normalised score",
    "table4": "Table 4: more D4RL datasets, average return",
    "table5": "Table 5: more D4RL datasets, normalised score",
}
OURS_COLUMNS = ("Latent", "Latent+P")


def load_raw(table: str) -> pd.DataFrame:
    """The table as printed: strings, so that the number of decimals (the rounding) is known."""
    path = DATA_DIR / f"paper_{table}.csv"
    return pd.read_csv(path, comment="#", dtype=str).set_index("dataset")


def load(table: str) -> pd.DataFrame:
    """The table as floats, indexed by the paper's dataset name (e.g. 'hopper-medium-expert(b)')."""
    return load_raw(table).astype(float)


def baselines(table: str) -> list[str]:
    return [c for c in load_raw(table).columns if c not in OURS_COLUMNS]


def _half_ulp(cell: str) -> float:
    """Half a unit in the last printed place: the largest rounding error of a printed number."""
    decimals = len(cell.split(".")[1]) if "." in cell else 0
    return 0.5 * 10.0 ** (-decimals)


@dataclass
class Mismatch:
    table: str
    dataset: str
    column: str
    printed_return: float
    implied_score: float
    printed_score: float
    tolerance: float

    @property
    def difference(self) -> float:
        return self.printed_score - self.implied_score


def check_consistency() -> list[Mismatch]:
    """Every cell of Table 3 (5) against the score its Table 2 (4) return implies; a cell is consistent
    when the two differ by no more than the rounding of both printed numbers allows."""
    out = []
    for ret_table, score_table in RETURN_TABLES.items():
        returns, scores = load_raw(ret_table), load_raw(score_table)
        for dataset in returns.index:
            lo, hi = reference_scores(dataset)
            for column in returns.columns:
                r_cell, s_cell = returns.at[dataset, column], scores.at[dataset, column]
                implied = 100.0 * (float(r_cell) - lo) / (hi - lo)
                tol = 100.0 * _half_ulp(r_cell) / (hi - lo) + _half_ulp(s_cell) + 1e-9
                if abs(float(s_cell) - implied) > tol:
                    out.append(Mismatch(score_table, dataset, column, float(r_cell), implied, float(s_cell),
                                        tol))
    return out


def mismatch_frame(mismatches: list[Mismatch]) -> pd.DataFrame:
    return pd.DataFrame([{"table": m.table, "dataset": m.dataset, "column": m.column,
                          "printed_return": m.printed_return, "implied_score": round(m.implied_score, 2),
                          "printed_score": m.printed_score, "difference": round(m.difference, 2),
                          "tolerance": round(m.tolerance, 3)} for m in mismatches],
                        columns=["table", "dataset", "column", "printed_return", "implied_score",
                                 "printed_score", "difference", "tolerance"])
