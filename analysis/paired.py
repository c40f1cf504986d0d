"""Paired comparisons of two settings over the same seeds (runs with one seed share their CVAE and their
evaluation start states, so seed is the pairing unit), and one-sample comparisons against a fixed reference
(the data's behaviour return): the paired t-test (t, df, two-sided p), the mean difference with its t
confidence interval, the exact sign-flip test (scipy's permutation test over all 2^n sign patterns of the
differences: distribution-free, but its two-sided p can never go below 2 / 2^n), the smallest true
difference the t-test detects with the given power (noncentral t) and Holm's step-down adjustment for a
family of comparisons."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import integrate, optimize, special, stats

NAN = float("nan")


@dataclass(frozen=True)
class Comparison:
    """a - b over n pairs (or a - reference). p_t: the t-test's two-sided p; p_exact: the exact sign-flip
    test's; p_floor: the smallest p_exact that n pairs can give; mde: the smallest true mean difference the
    two-sided t-test at `alpha` finds with probability `power`, were the sd of the differences the observed
    one."""

    n: int
    mean_a: float
    mean_b: float
    mean_diff: float
    sd_diff: float
    df: int
    t: float
    p_t: float
    ci_low: float
    ci_high: float
    p_exact: float
    p_floor: float
    mde: float
    confidence: float
    alpha: float
    power: float


def sign_flip_p(diffs) -> float:
    """Exact two-sided p of the sign-flip test of the mean difference: the share of the 2^n sign patterns
    whose |mean| is at least the observed |mean| (scipy.stats.permutation_test, every pattern)."""
    d = np.asarray(diffs, dtype=float)
    if len(d) == 0:
        return NAN
    if len(d) == 1 or not np.any(d):  # one pair: its two sign patterns are equally extreme
        return 1.0
    res = stats.permutation_test((d,), np.mean, permutation_type="samples", n_resamples=np.inf,
                                 alternative="two-sided")
    return float(res.pvalue)


def t_power(effect: float, n: int, alpha: float = 0.05) -> float:
    """Power of the two-sided one-sample (paired) t-test with n pairs at standardised effect
    (true mean difference / sd of the differences), from the test's definition: T = (Z + nc) / W with Z
    standard normal, nc = effect * sqrt(n) and W = sqrt(V / df), V chi-square with df = n - 1; P(|T| > crit)
    given W, integrated over W's density. (scipy's noncentral t is not used: for large nc it returns NaN or
    a power near 0 where the power is near 1.)"""
    df = n - 1
    crit = float(stats.t.ppf(1 - alpha / 2, df))
    nc = effect * math.sqrt(n)
    log_norm = (df / 2) * math.log(2) + math.lgamma(df / 2)

    def given(w: float) -> float:
        if w <= 0:
            return 0.0
        v = df * w * w  # the density of W = sqrt(V / df): f_V(df w^2) * 2 df w
        density = math.exp((df / 2 - 1) * math.log(v) - v / 2 - log_norm) * 2 * df * w
        return (special.ndtr(nc - crit * w) + special.ndtr(-nc - crit * w)) * density

    return float(integrate.quad(given, 0, np.inf, limit=200, epsabs=1e-12)[0])


@functools.lru_cache(maxsize=64)
def detectable_effect(n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The standardised effect (mean difference / sd of the differences) at which the two-sided paired t-test
    with n pairs reaches `power`; NaN below 2 pairs."""
    if n < 2:
        return NAN
    high = 1.0
    while t_power(high, n, alpha) < power:  # the power rises with the effect: widen the bracket until past
        high *= 2
    return float(optimize.brentq(lambda e: t_power(e, n, alpha) - power, 1e-9, high, xtol=1e-8))


def compare(a, b, confidence: float = 0.95, alpha: float = 0.05, power: float = 0.8) -> Comparison:
    """Paired comparison of a and b (equal length, element i of both from seed i); b may be one number (a
    fixed reference such as the data's behaviour return): then it is the one-sample t-test of a - b."""
    a = np.asarray(a, dtype=float)
    b = np.full_like(a, float(b)) if np.ndim(b) == 0 else np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired values must be two lists of equal length, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("paired values must be finite numbers")
    d = a - b
    n = len(d)
    mean = float(d.mean()) if n else NAN
    sd = float(d.std(ddof=1)) if n > 1 else NAN
    if n > 1 and sd > 0:
        se = sd / math.sqrt(n)
        t = mean / se
        p = float(2 * stats.t.sf(abs(t), n - 1))
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * se
    else:  # one pair, or differences without spread: no t-test
        t = p = half = NAN
    return Comparison(n=n, mean_a=float(a.mean()) if n else NAN, mean_b=float(b.mean()) if n else NAN,
                      mean_diff=mean, sd_diff=sd, df=n - 1, t=t, p_t=p, ci_low=mean - half,
                      ci_high=mean + half, p_exact=sign_flip_p(d), p_floor=2.0 / 2 ** n if n else NAN,
                      mde=detectable_effect(n, alpha, power) * sd if n > 1 else NAN, confidence=confidence,
                      alpha=alpha, power=power)


def holm(pvalues) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error), in the order given; NaN stays NaN and is not
    counted in the family."""
    ps = [float(p) for p in pvalues]
    idx = sorted((i for i, p in enumerate(ps) if not math.isnan(p)), key=lambda i: ps[i])
    m, out, running = len(idx), [NAN] * len(ps), 0.0
    for rank, i in enumerate(idx):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        out[i] = running
    return out
