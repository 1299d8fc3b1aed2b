"""The built-in synthetic ``beijing`` profile shows the stylised facts of SPEC section 6.

Each fact is measured over at least 10 seeds with ``marketsim.lab.facts``: platform_1 is the focal
platform, the other four keep a constant ratio of 0.3, and policies compared with each other run
on the same seeds (common random numbers). ``docs/model.md`` shows the same measurements over
more seeds (``tools/make_model_figures.py``). The many-seed version of fact 3 is marked slow:

    .venv/bin/python -m pytest tests/test_facts.py            # default, well under a minute
    .venv/bin/python -m pytest tests/test_facts.py -m slow    # fact 3 over 200 seeds
"""

from __future__ import annotations

import numpy as np
import pytest

from marketsim import profiles
from marketsim.core.profiles import beijing
from marketsim.lab import facts

# The days and bars are facts.py's, so docs/model.md states the ones asserted here.
SEEDS = facts.TEST_SEEDS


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


def _check_constant_ratios(profile, seeds, min_t, ratios=facts.RATIOS):
    revenue = facts.constant_ratio_sweep(seeds, ratios, profile)
    means = revenue.mean(axis=1)
    assert ratios[int(np.argmax(means))] == 1.0, dict(zip(ratios, means, strict=True))
    # The neighbour 0.9 competes with 1.0: the paired difference must be significantly positive.
    diff = facts.paired(revenue[-1], revenue[-2])
    assert diff.mean > 0 and diff.t > min_t, diff
    for k in range(len(ratios) - 1):
        assert facts.paired(revenue[-1], revenue[k]).t > min_t, ratios[k]


def test_fact3_always_accept_is_the_best_constant(profile):
    """Among constant ratios 0, 0.1, ..., 1 for platform 1, 1.0 earns the most (10 seeds), and
    beats its neighbours 0.9 and 0.8 over 40 paired seeds."""
    _check_constant_ratios(profile, facts.SWEEP_SEEDS, min_t=facts.SWEEP_MIN_T)
    _check_constant_ratios(
        profile, facts.NEIGHBOUR_SEEDS, min_t=facts.NEIGHBOUR_MIN_T, ratios=(0.8, 0.9, 1.0)
    )


@pytest.mark.slow
def test_fact3_always_accept_is_the_best_constant_many_seeds(profile):
    _check_constant_ratios(profile, facts.SLOW_SWEEP_SEEDS, min_t=facts.NEIGHBOUR_MIN_T)


def test_fact4_threshold_rule_beats_always_accept(profile):
    """The ``threshold`` agent (default parameters) earns >= 2% more than always-accept."""
    result = facts.threshold_gain(facts.THRESHOLD_SEEDS, profile)
    p = result["paired"]
    assert p.relative >= facts.MIN_THRESHOLD_GAIN, p
    assert p.relative_ci()[0] >= facts.MIN_THRESHOLD_GAIN, p  # and not by luck
    # It is state-dependent: ratios low in the centre at the evening peak, near 1 in the
    # periphery at night.
    ratio = np.mean([d["ratio_t"] for d in result["threshold_days"]], axis=0)  # (T, n)
    per_hour = 60 // profile.interval_minutes
    hourly = ratio.reshape(24, per_hour, -1).mean(axis=1)
    centre = profile.grid.ring <= 1
    assert hourly[17:20, centre].mean() < 0.85
    assert hourly[17:20, centre].mean() < hourly[17:20, ~centre].mean() - 0.05
    night = slice(*facts.NIGHT_HOURS)
    assert hourly[night, profile.grid.ring >= 2].mean() > 0.9
    assert hourly[night].mean() > hourly[17:20].mean() + 0.05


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
    assert thin["zero_or_one"] >= facts.ZERO_OR_ONE_MIN, thin
    assert thin["one_of_held"] >= facts.SPARSE_MIN_ONE, thin


def test_fact6_dense_and_sparse_platforms(profile):
    """From 6:00 to 22:00: where platform 1 holds idle drivers, the median is at least 3 and at
    most 25% hold exactly one; platform 5 holds exactly one in at least 40% of its cells. The
    volume is tens of thousands of orders a day."""
    dens = facts.platform_density(profile, SEEDS)
    dense, sparse = dens[0], dens[4]
    assert dense.median >= facts.DENSE_MIN_MEDIAN, dense
    assert dense.one_of_held <= facts.DENSE_MAX_ONE, dense
    assert sparse.one_of_held >= facts.SPARSE_MIN_ONE, sparse
    # Denser the larger the fleet: platform 1 to platform 5.
    assert [d.mean for d in dens] == sorted((d.mean for d in dens), reverse=True), dens
    assert profile.demand.sum() >= facts.MIN_DAILY_ORDERS, profile.demand.sum()


def test_density_statistics():
    # Platform 0: 4 cell-intervals with 0, 2 with 1, 3 with 2, 1 with 5 idle drivers.
    hist = np.array([[4, 2, 3, 0, 0, 1], [10, 0, 0, 0, 0, 0]])
    d, empty = facts.density(hist)
    assert d.held == pytest.approx(0.6)
    assert d.one_of_held == pytest.approx(2 / 6)
    assert d.zero_or_one == pytest.approx(0.6)
    assert d.median == 2  # of 1, 1, 2, 2, 2, 5
    assert d.mean == pytest.approx((2 + 6 + 5) / 10)
    assert (empty.held, empty.median, empty.one_of_held) == (0.0, 0, 0.0)


def test_sparse_profile_keeps_the_first_regime():
    """``beijing_sparse``: the same cells, a tenth of the volume, every platform sparse."""
    sparse = profiles.beijing_sparse()
    assert sparse.cells == profiles.beijing().cells
    assert 3_000 <= sparse.demand.sum() <= 4_500
    dens = facts.platform_density(sparse, range(3))
    assert dens[0].median == 1 and dens[0].one_of_held >= 0.6, dens[0]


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
