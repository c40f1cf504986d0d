"""analysis.paired on fixed inputs: against hand computations and scipy's own tests."""

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from analysis import paired

A = [11.2, 9.8, 10.0, 12.5, 8.1]
B = [8.9, 7.6, 7.5, 9.0, 8.3]


def test_paired_t_matches_the_hand_computation_and_scipy():
    c = paired.compare(A, B)
    d = [a - b for a, b in zip(A, B, strict=True)]  # 2.3, 2.2, 2.5, 3.5, -0.2
    mean = sum(d) / 5
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / 4)
    assert c.n == 5 and c.df == 4
    assert c.mean_diff == pytest.approx(2.06) and c.mean_diff == pytest.approx(mean)
    assert c.sd_diff == pytest.approx(sd)
    assert c.t == pytest.approx(mean / (sd / math.sqrt(5)))
    ref = stats.ttest_rel(A, B)
    assert c.t == pytest.approx(ref.statistic) and c.p_t == pytest.approx(ref.pvalue)
    half = 2.7764451051977987 * sd / math.sqrt(5)  # t(0.975, 4), from a printed table: 2.776
    assert (c.ci_low, c.ci_high) == pytest.approx((mean - half, mean + half))
    ci = ref.confidence_interval(0.95)
    assert (c.ci_low, c.ci_high) == pytest.approx((ci.low, ci.high))
    assert c.mean_a == pytest.approx(np.mean(A)) and c.mean_b == pytest.approx(np.mean(B))


def test_one_sample_against_a_fixed_reference():
    c = paired.compare(A, 8.2)
    ref = stats.ttest_1samp(A, 8.2)
    assert c.t == pytest.approx(ref.statistic) and c.p_t == pytest.approx(ref.pvalue) and c.df == 4
    assert c.mean_b == 8.2 and c.mean_diff == pytest.approx(np.mean(A) - 8.2)


def test_sign_flip_test_is_the_exact_enumeration_of_the_sign_patterns():
    d = np.array(A) - np.array(B)
    observed = abs(d.mean())
    hand = sum(abs((d * np.array(s)).mean()) >= observed - 1e-12
               for s in itertools.product((1, -1), repeat=5))
    assert paired.sign_flip_p(d) == pytest.approx(hand / 32)
    assert paired.compare(A, B).p_exact == pytest.approx(hand / 32)
    # all of one sign: only the pattern and its mirror are as extreme, the floor 2 / 2^n
    assert paired.sign_flip_p([1, 2, 3, 4, 5]) == pytest.approx(2 / 32)
    assert paired.compare([3, 4, 5], [1, 1, 1]).p_floor == pytest.approx(0.25)
    assert paired.sign_flip_p([0, 0, 0]) == 1.0


def test_detectable_effect_has_the_stated_power():
    # the standardised effect of a two-sided paired t-test at alpha 0.05, power 0.8 (G*Power / statsmodels'
    # TTestPower give 1.682 for n = 5 and 3.264 for n = 3)
    assert paired.detectable_effect(5) == pytest.approx(1.682, abs=1e-3)
    assert paired.detectable_effect(3) == pytest.approx(3.264, abs=1e-3)
    # large n: the normal approximation (z_0.975 + z_0.8) / sqrt(n) = 2.8016 / sqrt(n)
    assert paired.detectable_effect(400) * 20 == pytest.approx(2.8016, abs=0.01)
    # and the power at that effect, by simulation of the test itself (20000 t-tests of 5 pairs)
    rng = np.random.default_rng(0)
    d = rng.standard_normal((20000, 5)) + paired.detectable_effect(5)
    p = stats.ttest_1samp(d, 0.0, axis=1).pvalue
    assert (p < 0.05).mean() == pytest.approx(0.8, abs=0.01)
    # in points: the standardised effect times the sd of the differences
    c = paired.compare(A, B)
    assert c.mde == pytest.approx(paired.detectable_effect(5) * c.sd_diff)
    assert paired.t_power(0.0, 5) == pytest.approx(0.05)  # no effect: the test's own alpha
    # two pairs and large effects: scipy's noncentral t fails there (NaN, or a power near 0), the integral not
    assert paired.t_power(1.0, 400) == pytest.approx(1.0)
    assert paired.t_power(paired.detectable_effect(2), 2) == pytest.approx(0.8, abs=1e-6)


def test_holm_adjustment_by_hand():
    # sorted 0.01, 0.03, 0.04: 3 x 0.01 = 0.03, 2 x 0.03 = 0.06, max(0.06, 1 x 0.04) = 0.06
    assert paired.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    out = paired.holm([0.2, float("nan"), 0.6])
    assert out[0] == pytest.approx(0.4) and math.isnan(out[1]) and out[2] == pytest.approx(0.6)
    # 2 x 0.8 = 1.6, capped at 1; the larger p never gets a smaller adjusted one
    assert paired.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])


def test_no_spread_or_one_pair_gives_no_t_test():
    c = paired.compare([2.0, 3.0], [1.0, 2.0])  # differences 1, 1: no spread
    assert c.mean_diff == 1 and math.isnan(c.t) and math.isnan(c.p_t)
    one = paired.compare([2.0], [1.0])
    assert one.df == 0 and math.isnan(one.p_t) and math.isnan(one.mde) and one.p_exact == 1.0


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="equal length"):
        paired.compare([1, 2, 3], [1, 2])
    with pytest.raises(ValueError, match="finite"):
        paired.compare([1, float("nan")], [1, 2])
