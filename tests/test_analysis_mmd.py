"""The MMD simulations: BEAR's kernels and sampled estimator against closed forms, and the shape the
appendix describes for Figure 9 (with a large sigma the minimum sits at x = 0, in the hole of the support)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis import mmd


def test_kernels_at_fixed_inputs():
    d = np.array([0.0, 2.0, -2.0])
    assert mmd.kernel(d, "gaussian", 1.0) == pytest.approx([1.0, math.exp(-2.0), math.exp(-2.0)])
    assert mmd.kernel(d, "laplacian", 0.5) == pytest.approx([1.0, math.exp(-2.0), math.exp(-2.0)])
    with pytest.raises(ValueError, match="unknown kernel 'rbf'"):
        mmd.kernel(d, "rbf", 1.0)


def test_estimator_on_tiny_sets_by_hand():
    x, y = np.array([0.0, 1.0]), np.array([1.0])
    k1 = math.exp(-1 / 2)  # gaussian, sigma 1, |d| = 1
    kxx, kyy, kxy = (2 + 2 * k1) / 4, 1.0, (k1 + 1) / 2
    assert mmd.mmd_squared(x, y, "gaussian", 1.0) == pytest.approx(kxx + kyy - 2 * kxy)
    assert mmd.bear_mmd(x, y, "gaussian", 1.0) == pytest.approx(math.sqrt(kxx + kyy - 2 * kxy + 1e-6))


@pytest.mark.parametrize("m1,s1,m2,s2,sigma,n", [
    (0.0, 1.0, 0.0, 1.0, 1.0, 10),     # same distribution: only the V-statistic's diagonal bias is left
    (0.0, 1.0, 0.0, 0.5, 5.0, 10),     # Figure 8's set-up at x = 0.5
    (0.0, 1.0, 1.5, 0.5, 0.5, 20),
    (0.0, 1.0, -1.0, 2.0, 20.0, 200),  # many samples: close to the population MMD^2
])
def test_sampled_mmd_matches_closed_form(m1, s1, m2, s2, sigma, n):
    rng = np.random.default_rng(1)
    reps = 4000 if n <= 20 else 200
    x = rng.normal(m1, s1, (reps, n))
    y = rng.normal(m2, s2, (reps, n))
    est = mmd.mmd_squared(x, y, "gaussian", sigma)
    expected = mmd.expected_v_statistic_gaussians(m1, s1, m2, s2, sigma, n)
    se = est.std(ddof=1) / math.sqrt(reps)
    assert abs(est.mean() - expected) < 4 * se + 1e-12, (est.mean(), expected, se)
    assert se < 0.05 * max(expected, 1e-3) + 1e-3  # the check has teeth: the error bar is small


def test_closed_form_is_the_gaussian_integral():
    # E exp(-D^2 / (2 sigma)), D ~ N(mu, v), by numerical integration
    mu, v, sigma = 0.7, 1.3, 2.0
    d = np.linspace(-15, 15, 200001)
    pdf = np.exp(-(d - mu) ** 2 / (2 * v)) / math.sqrt(2 * math.pi * v)
    numeric = np.trapezoid(np.exp(-d ** 2 / (2 * sigma)) * pdf, d)
    assert mmd.gaussian_kernel_expectation(mu, v, sigma) == pytest.approx(numeric, rel=1e-8)


def _small(**kw):
    base = dict(samples=10, repeats=400, sigmas=(0.1, 20.0), fig8_x=(0.0, 2.0, 21), fig9_x=(-3.0, 3.0, 61))
    return mmd.Settings(**{**base, **kw})


def test_simulation_equals_the_estimator_on_fresh_draws():
    df = mmd.simulate(_small(repeats=2000))
    row = df[(df.figure == "figure8") & (df.kernel == "laplacian") & (df.sigma == 20.0) & (df.x == 0.5)].iloc[
        0
    ]
    rng = np.random.default_rng(7)
    fresh = mmd.bear_mmd(rng.normal(0, 0.5, (4000, 10)), rng.normal(0, 1, (4000, 10)), "laplacian", 20.0)
    se = math.hypot(row["sem"], fresh.std(ddof=1) / math.sqrt(4000))
    assert abs(row["mmd"] - fresh.mean()) < 4 * se


def test_figure9_large_sigma_minimum_at_zero_and_small_sigma_at_the_modes():
    df = mmd.simulate(_small())
    f9 = df[(df.figure == "figure9") & (df.kernel == "gaussian")]
    big = f9[f9.sigma == 20.0]
    assert abs(big.loc[big.mmd.idxmin(), "x"]) < 0.11
    # the curve is symmetric (antithetic draws) and x = 0 beats the behaviour modes +-1.5
    at = big.set_index("x")["mmd"]
    assert at[0.0] < at[1.5] and at[1.5] == pytest.approx(at[-1.5], rel=1e-5)
    small = f9[f9.sigma == 0.1]
    assert abs(abs(small.loc[small.mmd.idxmin(), "x"]) - 1.5) < 0.15


def test_spread_variance_is_the_square_of_the_std():
    std = mmd.simulate(_small(fig8_x=(0.0, 1.0, 5)))
    var = mmd.simulate(_small(spread="var", fig8_x=(0.0, 1.0, 5)))
    a = std[(std.figure == "figure8") & (std.x == 0.5)].mmd.to_numpy()
    b = var[(var.figure == "figure8") & (var.x == 0.25)].mmd.to_numpy()
    assert a == pytest.approx(b, rel=1e-5)
