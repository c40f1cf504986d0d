"""A run's eval.csv checked against its summary.json: every row numeric and finite, steps strictly increasing
and within the run, and the last row (the last k rows) giving the summary's final (last-k) numbers exactly."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import pandas as pd

from plas.train.run_dir import EVAL_COLUMNS, EVALS, DamagedFile, evals_sha256, read_eval_csv

# eval.csv holds repr() of the very floats summary.json was made from, so they agree to the last bit; the
# tolerance only absorbs the summation order of a mean.
_REL, _ABS = 1e-9, 1e-9


class BadEvals(ValueError):
    """An eval.csv that cannot be trusted; the message is the reason shown on the run's `left out:` line."""


def number(value) -> float | None:
    """A JSON number as a float (None for null); BadEvals for a string, a bool, or a non-finite number."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BadEvals(f"not a number: {value!r}")
    if not math.isfinite(value):
        raise BadEvals(f"non-finite number {value!r}")
    return float(value)


def _cell(row: dict, column: str, i: int, optional: bool) -> float | None:
    text = (row.get(column) or "").strip()
    if not text:
        if optional:
            return None
        raise BadEvals(f"{EVALS} row {i}: '{column}' is empty")
    try:
        value = float(text)
    except ValueError:
        raise BadEvals(f"{EVALS} row {i}: '{column}' is not a number ({text[:40]!r})") from None
    if not math.isfinite(value):
        raise BadEvals(f"{EVALS} row {i}: non-finite {column} ({text})")
    return value


def _rows(path: Path) -> pd.DataFrame:
    try:
        rows = read_eval_csv(path)
    except DamagedFile as e:  # a directory, a named pipe, a device, too large, not UTF-8
        raise BadEvals(f"{EVALS} unreadable: {e.reason}") from None
    except OSError as e:
        raise BadEvals(f"{EVALS} unreadable: {e.strerror or e}") from None
    except csv.Error as e:
        raise BadEvals(f"{EVALS} unreadable: not CSV ({e})") from None
    if rows and not {"step", "return_mean"} <= set(rows[0]):
        raise BadEvals(f"{EVALS} has no 'step' and 'return_mean' columns")
    out = []
    for i, row in enumerate(rows, start=1):
        step = _cell(row, "step", i, optional=False)
        if not step.is_integer() or step < 1:
            raise BadEvals(f"{EVALS} row {i}: step {row['step']} is not a positive whole number")
        out.append({"step": int(step), "return_mean": _cell(row, "return_mean", i, optional=False),
                    "normalized_score": _cell(row, "normalized_score", i, optional=True),
                    **{c: _cell(row, c, i, optional=True) for c in EVAL_COLUMNS
                       if c not in ("step", "return_mean", "normalized_score")}})
    return pd.DataFrame(out, columns=list(EVAL_COLUMNS))


def _order(df: pd.DataFrame, summary: dict) -> None:
    steps = list(df["step"])
    for i in range(1, len(steps)):
        if steps[i] == steps[i - 1]:
            raise BadEvals(f"{EVALS}: step {steps[i]} appears twice (rows {i} and {i + 1})")
        if steps[i] < steps[i - 1]:
            raise BadEvals(f"{EVALS}: steps out of order (row {i + 1}: step {steps[i]} after {steps[i - 1]})")
    done = summary.get("policy_steps_done")
    if steps and isinstance(done, int) and not isinstance(done, bool) and steps[-1] > done:
        raise BadEvals(f"{EVALS}: step {steps[-1]} is beyond the run's policy_steps_done {done}")


def _agree(what: str, recorded, computed: float | None) -> None:
    try:
        value = number(recorded)
    except BadEvals as e:
        raise BadEvals(f"summary.json {what}: {e}") from None
    if value is None and computed is None:
        return
    if value is None or computed is None or not math.isclose(value, computed, rel_tol=_REL, abs_tol=_ABS):
        show = lambda v: "null" if v is None else f"{v:.6g}"  # noqa: E731
        raise BadEvals(f"{EVALS} disagrees with summary.json: {what} {show(value)} in the summary, "
                       f"{show(computed)} from {EVALS}")


def _mean(values: pd.Series) -> float | None:
    v = values.dropna()
    return float(v.mean()) if len(v) else None


def checked_evals(run_dir: Path, summary: dict) -> pd.DataFrame | None:
    """The run's evaluations (one row per eval.csv line, numbers), None when there is no eval.csv; BadEvals
    naming the first problem. Only a completed run's summary is compared (a running one is still writing)."""
    path = Path(run_dir) / EVALS
    # anything else at that path (a directory, a dead link) is rejected by _rows
    if not os.path.lexists(path):
        return None
    df = _rows(path)
    _order(df, summary)
    last = df.iloc[-1] if len(df) else None
    _agree("final_return", summary.get("final_return"), None if last is None else float(last["return_mean"]))
    _agree("final_normalized_score", summary.get("final_normalized_score"),
           None if last is None or pd.isna(last["normalized_score"]) else float(last["normalized_score"]))
    k = summary.get("last_k")
    if isinstance(k, int) and not isinstance(k, bool) and k >= 1:
        tail = df.tail(k)
        _agree(f"last_k_return (k = {k})", summary.get("last_k_return"), _mean(tail["return_mean"]))
        _agree(f"last_k_normalized_score (k = {k})", summary.get("last_k_normalized_score"),
               _mean(tail["normalized_score"]))
    recorded = summary.get("eval_csv_sha256")  # (runs written before plas recorded it have none)
    if isinstance(recorded, str) and evals_sha256(path) != recorded:
        raise BadEvals(f"{EVALS} was changed after the run wrote it (its sha256 is not the one summary.json "
                       "records)")
    return df
