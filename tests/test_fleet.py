"""Tests of marketsim.core.fleet: the supply process and the discount option (SPEC section 3).

Laws checked in distribution over many seeds, with tolerances of several standard errors
(the seeds are fixed, so the tests are deterministic):

- the initial fleet is n[m, 0]; new drivers between t and t + 1 are Poisson(max(0, n[m,t+1] -
  n[m,t])), uniform over cells;
- each idle driver goes offline with probability p = max(0, (n[m,t] - n[m,t+1]) / n[m,t]),
  independently of the others and of its past (the fleet implements this with an Exp(1)
  patience per driver against the summed hazard -log(1 - p), which must give the same law);
- busy drivers never go offline;
- in a (platform, cell) with k idle drivers, ratio a turns the option on for floor(a k) or
  ceil(a k) drivers, a k on average, and always for the ones of highest preference.
"""

from __future__ import annotations

import numpy as np
import pytest

from marketsim.core.fleet import Fleet, SupplyPlan, draw_supply, offline_probability
from marketsim.core.grid import HexGrid
from marketsim.core.profiles import Profile

GRID1 = HexGrid.disk(radius=1)


def supply_profile(supply: np.ndarray, grid: HexGrid = GRID1) -> Profile:
    """A profile with the given (P, T) mean online drivers and no demand."""
    supply = np.asarray(supply, dtype=np.float64)
    n_platforms, horizon = supply.shape
    n = grid.n_cells
    return Profile(
        name="supply_test",
        cells=grid.cells,
        demand=np.zeros((horizon, n, 3)),
        od=np.full((n, n), 1.0 / n),
        supply=supply,
        platforms=tuple(f"platform_{k + 1}" for k in range(n_platforms)),
        center=grid.center,
    )


def fleet_of(plan: SupplyPlan, n_platforms: int, n_cells: int) -> Fleet:
    fleet = Fleet(n_platforms, n_cells)
    fleet.join(plan, 0)
    return fleet


# --- the plan ---------------------------------------------------------------------------------


def test_offline_probability_by_hand() -> None:
    # n = 10, 8, 8, 12, 0, 0: p = 2/10, 0, 0 (growth), 12/12, 0 (0 drivers), 0 (last interval).
    p = offline_probability(np.array([[10.0, 8.0, 8.0, 12.0, 0.0, 0.0]]))
    np.testing.assert_allclose(p, [[0.2, 0.0, 0.0, 1.0, 0.0, 0.0]])
    assert p.shape == (1, 6)


def test_initial_fleet_and_plan_layout() -> None:
    supply = np.array([[10.4, 12.0, 11.0, 15.0], [3.0, 3.0, 0.5, 0.5]])
    plan = draw_supply(supply_profile(supply), 4, np.random.default_rng(0))
    # The initial fleet is round(n[m, 0]) drivers: 10 and 3.
    first = slice(plan.start[0], plan.start[1])
    assert np.bincount(plan.platform[first], minlength=2).tolist() == [10, 3]
    assert plan.start[0] == 0 and plan.start[-1] == len(plan.platform)
    assert np.all(np.diff(plan.start) >= 0)
    for arr in (plan.cell, plan.preference, plan.patience):
        assert len(arr) == len(plan.platform)
    assert np.all((plan.cell >= 0) & (plan.cell < 7))
    assert np.all((plan.preference >= 0) & (plan.preference < 1))
    assert np.all(plan.patience > 0)
    # No growth of platform 2 after t = 1 (3 -> 3 -> 0.5 -> 0.5): nobody of it joins later.
    later = slice(plan.start[1], plan.start[-1])
    assert not np.any(plan.platform[later] == 1)
    # Hazard -log(1 - p): platform 2 loses 2.5 / 3 of its idle drivers from t = 1 to 2.
    np.testing.assert_allclose(plan.hazard[1, 1], -np.log(0.5 / 3.0))
    np.testing.assert_allclose(plan.hazard[0], -np.log1p(-offline_probability(supply)[0]))


def test_new_drivers_are_poisson_growth_uniform_over_cells() -> None:
    supply = np.array([[5.0, 9.0, 8.0, 11.5], [2.0, 2.5, 2.5, 2.0]])
    growth = np.array([[4.0, 0.0, 3.5], [0.5, 0.0, 0.0]])  # max(0, n[t+1] - n[t])
    profile = supply_profile(supply)
    seeds = 2000
    joins = np.zeros((seeds, 2, 3))
    cells = np.zeros(7)
    for s in range(seeds):
        plan = draw_supply(profile, 4, np.random.default_rng(s))
        for t in range(1, 4):
            part = slice(plan.start[t], plan.start[t + 1])
            joins[s, :, t - 1] = np.bincount(plan.platform[part], minlength=2)
        cells += np.bincount(plan.cell, minlength=7)
    mean, var = joins.mean(axis=0), joins.var(axis=0)
    se = np.sqrt(growth / seeds)
    assert np.all(np.abs(mean - growth) <= 4.5 * se + 1e-12), mean
    # Poisson: variance equals the mean (where there is growth).
    has = growth > 0
    np.testing.assert_allclose(var[has], growth[has], rtol=0.15)
    assert np.all(var[~has] == 0)
    # Uniform over the 7 cells: chi-square with 6 degrees of freedom.
    expected = cells.sum() / 7
    assert ((cells - expected) ** 2 / expected).sum() < 30


# --- joining, idleness, counts ----------------------------------------------------------------


def test_join_brings_planned_drivers_online_idle_and_off() -> None:
    plan = draw_supply(supply_profile([[4.0, 9.0, 9.0]]), 3, np.random.default_rng(3))
    fleet = fleet_of(plan, 1, 7)
    assert len(fleet) == 4
    fleet.option_on[:] = True
    fleet.busy_until[:] = 5
    fleet.join(plan, 1)
    new = slice(plan.start[1], plan.start[2])
    k = new.stop - new.start
    assert len(fleet) == 4 + k and k > 0
    np.testing.assert_array_equal(fleet.preference[4:], plan.preference[new])
    np.testing.assert_array_equal(fleet.cell[4:], plan.cell[new])
    assert not fleet.option_on[4:].any() and fleet.option_on[:4].all()
    np.testing.assert_array_equal(fleet.idle(1), np.arange(4, 4 + k))  # the old ones are busy
    assert np.all(fleet.earnings[4:] == 0) and np.all(fleet.exposure[4:] == 0)


def test_counts_match_a_loop() -> None:
    rng = np.random.default_rng(0)
    fleet = Fleet(3, 7)
    fleet.platform = rng.integers(0, 3, 50)
    fleet.cell = rng.integers(0, 7, 50)
    fleet.option_on = rng.random(50) < 0.5
    idx = np.flatnonzero(rng.random(50) < 0.7)
    expected = np.zeros((3, 7, 2), dtype=np.int64)
    for k in idx:
        expected[fleet.platform[k], fleet.cell[k], int(fleet.option_on[k])] += 1
    np.testing.assert_array_equal(fleet.counts(idx), expected)
    np.testing.assert_array_equal(fleet.counts(idx, by_option=False), expected.sum(axis=2))


# --- the offline process ----------------------------------------------------------------------


def test_busy_drivers_never_go_offline() -> None:
    # p = 1 between t = 0 and 1 (n: 20 -> 0): every idle driver leaves, no busy one.
    plan = draw_supply(supply_profile([[20.0, 0.0, 0.0]]), 3, np.random.default_rng(0))
    fleet = fleet_of(plan, 1, 7)
    fleet.busy_until[:8] = np.array([2, 2, 3, 5, 2, 9, 2, 4])  # busy past t = 1
    fleet.busy_until[8:12] = 1  # free again at t = 1: treated as idle, may leave
    busy_ids = set(fleet.preference[:8].tolist())
    left = fleet.go_offline(plan.hazard[:, 0], 1)
    assert left == 12 and len(fleet) == 8
    assert set(fleet.preference.tolist()) == busy_ids
    # Busy drivers gathered no exposure.
    assert np.all(fleet.exposure == 0)


def test_offline_process_is_independent_bernoulli() -> None:
    """N = 40 idle drivers; p = 0.3, then 0.5, then 0.2 (n = 40, 28, 14, 11.2).

    Offline counts per step are Binomial(survivors, p): mean N p, variance N p (1 - p) at the
    first step; each driver survives to the end with probability 0.7 * 0.5 * 0.8 = 0.28,
    whatever happened to the others.
    """
    p = np.array([0.3, 0.5, 0.2])
    supply = np.array([[40.0, 28.0, 14.0, 11.2]])
    np.testing.assert_allclose(offline_probability(supply)[0, :3], p)
    profile = supply_profile(supply)
    seeds = 3000
    left = np.zeros((seeds, 3))
    survivors_first_half = np.zeros(seeds)
    for s in range(seeds):
        plan = draw_supply(profile, 4, np.random.default_rng(s))
        fleet = fleet_of(plan, 1, 7)
        assert len(fleet) == 40
        for t in range(3):
            n_before = len(fleet)
            left[s, t] = fleet.go_offline(plan.hazard[:, t], t + 1)
            assert len(fleet) == n_before - left[s, t]
        survivors_first_half[s] = (
            plan.preference[:40][np.isin(plan.preference[:40], fleet.preference)] < 0.5
        ).sum()
    survivors = 40 - left.cumsum(axis=1)
    # Step 1: Binomial(40, 0.3).
    assert abs(left[:, 0].mean() - 12.0) < 4.5 * np.sqrt(40 * 0.3 * 0.7 / seeds)
    assert left[:, 0].var() == pytest.approx(40 * 0.3 * 0.7, rel=0.12)
    # Steps 2 and 3: mean of left / survivors before the step equals p.
    for t in (1, 2):
        before = survivors[:, t - 1]
        assert left[:, t].sum() / before.sum() == pytest.approx(p[t], abs=0.015)
        # Conditional variance: E[(left - p S)^2] = E[S] p (1 - p).
        resid = ((left[:, t] - p[t] * before) ** 2).mean()
        assert resid == pytest.approx(before.mean() * p[t] * (1 - p[t]), rel=0.12)
    assert survivors[:, 2].mean() / 40 == pytest.approx(0.28, abs=0.01)
    # Leaving does not depend on preference (a driver's score and patience are independent).
    assert survivors_first_half.mean() == pytest.approx(0.28 * 20, abs=0.25)


def test_exposure_only_while_idle() -> None:
    """A driver busy during the first transition faces only the second one's p.

    n = 30, 15, 7.5 (p = 0.5 each step). Drivers 0-14 are busy until t = 2, so they are
    exposed only to the transition 1 -> 2 (leave with probability 0.5); drivers 15-29 to both
    (leave by t = 2 with probability 0.75).
    """
    profile = supply_profile(np.array([[30.0, 15.0, 7.5]]))
    seeds = 2000
    gone = np.zeros((seeds, 2))
    for s in range(seeds):
        plan = draw_supply(profile, 3, np.random.default_rng(s))
        fleet = fleet_of(plan, 1, 7)
        fleet.busy_until[:15] = 2
        ids = fleet.preference.copy()
        fleet.go_offline(plan.hazard[:, 0], 1)
        fleet.go_offline(plan.hazard[:, 1], 2)
        still = np.isin(ids, fleet.preference)
        gone[s] = 15 - still[:15].sum(), 15 - still[15:].sum()
    assert gone[:, 0].mean() / 15 == pytest.approx(0.5, abs=0.015)
    assert gone[:, 1].mean() / 15 == pytest.approx(0.75, abs=0.015)


def test_go_offline_keeps_driver_fields_aligned() -> None:
    plan = draw_supply(supply_profile([[30.0, 15.0, 15.0]]), 3, np.random.default_rng(5))
    fleet = fleet_of(plan, 1, 7)
    fleet.earnings[:] = np.arange(30.0)
    fleet.busy_until[:] = np.arange(30) % 3  # some busy past t = 1
    fleet.option_on[:] = np.arange(30) % 2 == 0
    fleet.go_offline(plan.hazard[:, 0], 1)
    assert 0 < len(fleet) < 30
    # Driver k had preference plan.preference[k]: every field must still belong to it.
    k = np.array([int(np.flatnonzero(plan.preference[:30] == x)[0]) for x in fleet.preference])
    np.testing.assert_array_equal(fleet.earnings, np.arange(30.0)[k])
    np.testing.assert_array_equal(fleet.busy_until, k % 3)
    np.testing.assert_array_equal(fleet.option_on, k % 2 == 0)
    np.testing.assert_array_equal(fleet.cell, plan.cell[k])
    np.testing.assert_array_equal(fleet.patience, plan.patience[k])
    assert np.all(fleet.busy_until[fleet.exposure > 0] <= 1)


# --- the discount option ----------------------------------------------------------------------


def option_fleet(rng: np.random.Generator, sizes: dict[tuple[int, int], int]) -> Fleet:
    """A fleet of 2 platforms on 7 cells with ``sizes[(platform, cell)]`` idle drivers."""
    fleet = Fleet(2, 7)
    platform, cell = [], []
    for (m, c), k in sizes.items():
        platform += [m] * k
        cell += [c] * k
    n = len(platform)
    order = rng.permutation(n)  # groups interleaved
    fleet.platform = np.array(platform, dtype=np.int64)[order]
    fleet.cell = np.array(cell, dtype=np.int64)[order]
    fleet.preference = rng.random(n)
    fleet.busy_until = np.zeros(n, dtype=np.int64)
    fleet.option_on = rng.random(n) < 0.5  # whatever the last action left
    return fleet


def test_set_options_picks_highest_preference_with_stochastic_rounding() -> None:
    sizes = {(0, 0): 7, (0, 3): 4, (1, 0): 5, (1, 6): 1, (0, 5): 10}
    ratios = np.zeros((2, 7))
    ratios[0, 0], ratios[0, 3], ratios[1, 0], ratios[1, 6], ratios[0, 5] = 0.3, 1.0, 0.5, 0.6, 0.0
    draws = 3000
    n_on = {g: np.zeros(draws) for g in sizes}
    for s in range(draws):
        rng = np.random.default_rng(s)
        fleet = option_fleet(rng, sizes)
        fleet.set_options(np.arange(len(fleet)), ratios, rng)
        for (m, c), k in sizes.items():
            grp = np.flatnonzero((fleet.platform == m) & (fleet.cell == c))
            on = fleet.option_on[grp]
            a = ratios[m, c]
            count = int(on.sum())
            assert count in (np.floor(a * k), np.ceil(a * k)), (m, c, count)
            # The drivers turned on are the ones with the highest preference.
            pref = fleet.preference[grp]
            if 0 < count < k:
                assert pref[on].min() > pref[~on].max(), (m, c)
            n_on[m, c][s] = count
        # Cells without drivers and other cells' ratios do not matter; nobody else changed.
        assert not fleet.option_on[(fleet.platform == 0) & (fleet.cell == 5)].any()
    for (m, c), k in sizes.items():
        a = ratios[m, c]
        frac = a * k - np.floor(a * k)
        se = np.sqrt(frac * (1 - frac) / draws)
        assert abs(n_on[m, c].mean() - a * k) <= 4.5 * se + 1e-9, ((m, c), n_on[m, c].mean())


def test_set_options_leaves_busy_drivers_alone() -> None:
    rng = np.random.default_rng(0)
    fleet = option_fleet(rng, {(0, 0): 6, (1, 2): 6})
    before = fleet.option_on.copy()
    busy = np.arange(len(fleet)) % 3 == 0
    fleet.busy_until[busy] = 4
    idle = fleet.idle(0)
    fleet.set_options(idle, np.ones((2, 7)), rng)
    np.testing.assert_array_equal(fleet.option_on[busy], before[busy])
    assert fleet.option_on[idle].all()
    fleet.set_options(idle, np.zeros((2, 7)), rng)
    assert not fleet.option_on[idle].any()
    fleet.set_options(np.zeros(0, dtype=np.int64), np.ones((2, 7)), rng)  # no idle drivers
    assert not fleet.option_on[idle].any()


def test_set_options_groups_by_platform_and_cell() -> None:
    # Platform 0 says 1.0 in cell 2, platform 1 says 0.0 there: each platform's drivers follow
    # their own platform's ratio, whatever their preference.
    rng = np.random.default_rng(1)
    fleet = option_fleet(rng, {(0, 2): 5, (1, 2): 5})
    ratios = np.zeros((2, 7))
    ratios[0, 2] = 1.0
    fleet.set_options(np.arange(10), ratios, rng)
    np.testing.assert_array_equal(fleet.option_on, fleet.platform == 0)
