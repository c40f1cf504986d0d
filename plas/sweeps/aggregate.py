"""A trial's score over its K seeds (`hydra.sweeper.seeds_per_trial`): the members' mean, or a one-sided
Student-t confidence bound on it (`objective_aggregate: lcb`), the pessimistic side for the study's direction:

    mean = sum(x) / K,  s = sample standard deviation (ddof 1),  se = s / sqrt(K)
    lcb  = mean - t(level; K - 1) * se     (direction maximize; minimize: mean + t(level; K - 1) * se)

with t(level; K - 1) the level-quantile of Student's t with K - 1 degrees of freedom (scipy.stats.t): a
configuration's true mean score over seeds is at least lcb with probability `level` if its seeds' scores are
roughly normal (a 90% bound is not a statement that holds for 90% of studies' winners: the winner of many
trials is chosen for its high scores). Every trial's row also gives the two-sided interval
mean -/+ t((1 + level) / 2; K - 1) * se."""

from __future__ import annotations

import math

AGGREGATES = ("mean", "lcb")


def t_quantile(q: float, dof: int) -> float:
    """Student's t quantile (scipy, the `analysis` extra: imported here only)."""
    from scipy.stats import t

    return float(t.ppf(q, dof))


def has_scipy() -> bool:
    try:
        import scipy.stats  # noqa: F401
    except ImportError:
        return False
    return True


def aggregate(values: list[float], how: str = "mean", level: float = 0.9, maximize: bool = True) -> dict:
    """The members' scores summarised: value (the objective: the mean, or the bound), mean, std (ddof 1),
    lcb (the one-sided bound at `level`, pessimistic for the direction) and ci_low / ci_high (the two-sided
    interval at `level`); bounds are None for one value (or without scipy, for `mean`)."""
    if how not in AGGREGATES:
        raise ValueError(f"objective_aggregate must be one of {', '.join(AGGREGATES)}, got {how!r}")
    n = len(values)
    if n == 0:
        raise ValueError("no member scores to aggregate")
    mean = math.fsum(values) / n
    out = {"mean": mean, "std": None, "lcb": None, "ci_low": None, "ci_high": None, "n": n}
    if n > 1:
        std = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))
        out["std"] = std
        if how == "lcb" or has_scipy():
            se = std / math.sqrt(n)
            one, two = t_quantile(level, n - 1) * se, t_quantile((1 + level) / 2, n - 1) * se
            out["lcb"] = mean - one if maximize else mean + one
            out["ci_low"], out["ci_high"] = mean - two, mean + two
    if how == "lcb" and out["lcb"] is None:
        raise ValueError("objective_aggregate=lcb needs at least 2 member scores")
    out["value"] = mean if how == "mean" else out["lcb"]
    return out


def describe(how: str, level: float, objective: str) -> str:
    """The objective's name as a study records it: 'mean(final_normalized_score)',
    'lcb90(final_normalized_score)' (a one-sided t bound at level 0.9)."""
    return f"mean({objective})" if how == "mean" else f"lcb{level * 100:g}({objective})"
