"""The percentile bootstrap of paired differences, on data with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from marketsim.lab.stats import bootstrap_difference, paired_difference


def test_covers_the_true_shift_at_about_the_nominal_rate() -> None:
    # b: a day's shared demand; a = b + true shift + noise. 400 repetitions of 30 pairs.
    rng = np.random.default_rng(20240611)
    shift, repetitions, n = 0.7, 400, 30
    covered = 0
    for rep in range(repetitions):
        b = rng.normal(100.0, 20.0, n)
        a = b + shift + rng.normal(0.0, 1.0, n)
        ci = bootstrap_difference(a, b, resamples=2_000, seed=rep)
        assert ci.low <= ci.mean <= ci.high
        covered += ci.low <= shift <= ci.high
    rate = covered / repetitions
    # The percentile bootstrap runs slightly below its nominal 95% at n = 30; a binomial
    # standard error at 400 repetitions is about 1.1 points.
    assert 0.90 <= rate <= 0.98, rate


def test_intervals_narrow_as_pairs_grow_and_agree_with_t_for_normal_data() -> None:
    rng = np.random.default_rng(3)
    widths = []
    for n in (20, 80, 320):
        d = rng.normal(1.0, 2.0, n)
        ci = bootstrap_difference(d, np.zeros(n), resamples=4_000)
        widths.append(ci.high - ci.low)
        if n == 320:
            t = paired_difference(d, np.zeros(n))
            assert ci.low == pytest.approx(t.low, abs=0.05)
            assert ci.high == pytest.approx(t.high, abs=0.05)
    assert widths[0] > widths[1] > widths[2]
    # Width ~ 1 / sqrt(n): quadrupling n about halves it.
    assert widths[1] / widths[2] == pytest.approx(2.0, rel=0.25)


def test_a_constant_difference_has_a_zero_width_interval() -> None:
    b = np.array([3.0, 7.5, 1.25, 10.0])
    ci = bootstrap_difference(b + 2.5, b)
    assert (ci.mean, ci.low, ci.high) == (2.5, 2.5, 2.5)
    assert (ci.n, ci.wins, ci.ties) == (4, 4, 0)
    same = bootstrap_difference(b, b)
    assert (same.low, same.high, same.ties, same.wins) == (0.0, 0.0, 4, 0)


def test_reproducible_from_its_seed() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=15), rng.normal(size=15)
    assert bootstrap_difference(a, b, seed=5) == bootstrap_difference(a, b, seed=5)
    assert bootstrap_difference(a, b, seed=5) != bootstrap_difference(a, b, seed=6)
    one = bootstrap_difference([4.0], [1.0])
    assert (one.mean, one.low, one.high) == (3.0, 3.0, 3.0)


@pytest.mark.parametrize(
    ("a", "b", "kwargs"),
    [
        ([1.0, 2.0], [1.0], {}),
        ([], [], {}),
        ([1.0], [1.0], {"confidence": 1.0}),
        ([1.0], [1.0], {"resamples": 0}),
    ],
)
def test_bad_input_is_rejected(a: list[float], b: list[float], kwargs: dict) -> None:
    with pytest.raises(ValueError):
        bootstrap_difference(a, b, **kwargs)
