"""The built-in synthetic ``beijing`` profile shows the stylised facts of SPEC section 6.

Each fact is measured over at least 10 seeds with ``marketsim.facts``: platform_1 is the focal
platform, the other four keep a constant ratio of 0.3, and policies compared with each other run
on the same seeds (common random numbers). ``docs/model.md`` shows the same measurements over
more seeds (``tools/make_model_figures.py``). The many-seed version of fact 3 is marked slow:

    .venv/bin/python -m pytest tests/test_facts.py            # default, well under a minute
    .venv/bin/python -m pytest tests/test_facts.py -m slow    # fact 3 over 200 seeds
"""

from __future__ import annotations

import numpy as np
import pytest

from marketsim import facts
from marketsim.profiles import beijing

SEEDS = range(10)
SWEEP_SEEDS = range(20)  # fact 3: 1.0 vs 0.9 is close, so more seeds than the others
THRESHOLD_SEEDS = range(20)
SLOW_SWEEP_SEEDS = range(200)


@pytest.fixture(scope="module")
def profile():
    return beijing()


def test_fact1_discount_express_share(profile):
    """83.7% (+-1%) of orders request Discount Express (types 1 and 3); type 1 is the largest."""
    shares = facts.type_shares(profile, SEEDS)
    discount = shares[0] + shares[2]
    assert abs(discount - facts.DISCOUNT_TARGET) <= 0.01, shares
    assert shares[0] == shares.max(), shares
    # The profile's own means say the same (the realised shares are not a lucky draw).
    expected = facts.expected_type_shares(profile)
    assert abs(expected[0] + expected[2] - facts.DISCOUNT_TARGET) <= 0.005, expected
    assert np.argmax(expected) == 0


def test_fact2_match_rate_always_accepting(profile):
    """Platform 1 always accepting: idle-driver match rate over the day in [0.72, 0.85]."""
    rates = facts.match_rate(profile, SEEDS)
    lo, hi = facts.MATCH_RATE_RANGE
    assert lo <= rates.mean() <= hi, rates
    assert np.all((rates > lo - 0.05) & (rates < hi + 0.05)), rates  # no seed far outside


def _check_constant_ratios(profile, seeds, min_t):
    revenue = facts.constant_ratio_sweep(seeds, facts.RATIOS, profile)
    means = revenue.mean(axis=1)
    assert facts.RATIOS[int(np.argmax(means))] == 1.0, dict(zip(facts.RATIOS, means, strict=True))
    # 0.9 competes with 1.0: the paired difference must be significantly positive.
    diff = facts.paired(revenue[-1], revenue[-2])
    assert diff.mean > 0 and diff.t > min_t, diff
    for k in range(len(facts.RATIOS) - 1):
        assert facts.paired(revenue[-1], revenue[k]).t > min_t, facts.RATIOS[k]


def test_fact3_always_accept_is_the_best_constant(profile):
    """Among constant ratios 0, 0.1, ..., 1 for platform 1, 1.0 earns the most (20 seeds)."""
    _check_constant_ratios(profile, SWEEP_SEEDS, min_t=3.0)


@pytest.mark.slow
def test_fact3_always_accept_is_the_best_constant_many_seeds(profile):
    _check_constant_ratios(profile, SLOW_SWEEP_SEEDS, min_t=5.0)


def test_fact4_threshold_rule_beats_always_accept(profile):
    """The ``threshold`` agent (default parameters) earns >= 2% more than always-accept."""
    result = facts.threshold_gain(THRESHOLD_SEEDS, profile)
    p = result["paired"]
    assert p.relative >= facts.MIN_THRESHOLD_GAIN, p
    assert p.relative_ci()[0] >= facts.MIN_THRESHOLD_GAIN, p  # and not by luck
    # It is state-dependent: ratios below 1 in the centre at the peaks, about 1 at night.
    ratio = np.mean([d["ratio_t"] for d in result["threshold_days"]], axis=0)  # (T, n)
    per_hour = 60 // profile.interval_minutes
    hourly = ratio.reshape(24, per_hour, -1).mean(axis=1)
    centre = profile.grid.ring <= 1
    assert hourly[17:20, centre].mean() < 0.85
    assert hourly[1:5].mean() > 0.95


def test_fact5_peaks_and_thin_fleet(profile):
    """Demand peaks in the morning and the evening; supply does not follow the evening peak;
    platform 5 has the smallest fleet and most cells hold zero or one of its drivers."""
    pk = facts.peaks(profile)
    assert 6 <= pk["morning_peak"] <= 10, pk
    assert 16 <= pk["evening_peak"] <= 21, pk
    assert pk["midday_trough"] < 0.8, pk  # two distinct peaks
    assert pk["night_to_peak"] < 0.25, pk
    assert pk["supply_peak"] < pk["evening_peak"] - 3, pk
    assert pk["supply_change_into_evening"] < 0.95, pk  # falls into the evening peak
    assert pk["demand_per_driver_evening_vs_morning"] > 1.2, pk

    supply = profile.supply
    assert np.all(supply[4] < np.delete(supply, 4, axis=0)), "platform_5 is not the smallest"
    thin = facts.sparse_fleet(profile, SEEDS)
    assert thin["platform"] == 4
    assert thin["zero_or_one"] >= 0.5, thin
    assert thin["one_of_held"] >= 0.5, thin


def test_agent_and_constant_paths_agree(profile):
    """``focal_day`` runs constants on ``Market`` and agents through ``MarketEnv``: the same
    seed and policy give the same day either way."""
    import agents

    agent = facts.make_threshold(profile)
    always = agents.make("always_accept", agent.observation_space, agent.action_space)
    via_env = facts.focal_day(profile, always, seed=3)
    via_market = facts.focal_day(profile, 1.0, seed=3)
    for key in ("revenue", "revenue_discount", "matched", "idle"):
        assert via_env[key] == pytest.approx(via_market[key]), key
    np.testing.assert_allclose(via_env["revenue_t"], via_market["revenue_t"])
    np.testing.assert_array_equal(via_env["orders"], via_market["orders"])


def test_paired_statistics():
    a = np.array([10.0, 12.0, 11.0, 13.0])
    b = np.array([9.0, 11.0, 10.5, 12.0])
    p = facts.paired(a, b)
    assert p.mean == pytest.approx(0.875)
    assert p.se == pytest.approx(np.std(a - b, ddof=1) / 2)
    assert p.relative == pytest.approx(a.mean() / b.mean() - 1)
    assert p.ci()[0] < p.mean < p.ci()[1]
    with pytest.raises(ValueError):
        facts.paired(a, b[:3])
