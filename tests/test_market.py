"""Tests of marketsim.core.demand and marketsim.core.market: one day of the market (SPEC 3, 4).

- demand: Poisson counts with the profile's means, destinations from the OD rows (constant
  or per interval), orders sorted by (interval, origin, type);
- common random numbers: one seed, different actions, the same orders and supply plan;
- fares and trip durations, hand-computed on the 7-cell disk (cells as in test_integrator.py:
  0 is the centre, 1..6 ring 1; d(0, k) = 1, d(1, 6) = d(2, 5) = d(3, 4) = 2), and over whole
  days against an independent recomputation from the matched pairs;
- drivers conserved across a day, with every driver's identity followed (its preference, a
  continuous random number, is unique);
- expiry: patience 1 drops unmatched orders after their interval, patience 2 keeps them one
  more, older orders first.
"""

from __future__ import annotations

import numpy as np
import pytest

from marketsim.core.demand import draw_day
from marketsim.core.fares import Fares, trip_intervals
from marketsim.core.fleet import Fleet, SupplyPlan
from marketsim.core.grid import HexGrid
from marketsim.core.market import Market, gini
from marketsim.core.profiles import Profile, beijing, synthetic_profile

GRID1 = HexGrid.disk(radius=1)
N_PLATFORMS = 2


def tiny_profile(
    horizon: int = 4,
    demand: np.ndarray | float = 0.0,
    supply: np.ndarray | float = 0.0,
    od: np.ndarray | None = None,
    n_platforms: int = N_PLATFORMS,
    **kwargs,
) -> Profile:
    n = GRID1.n_cells
    return Profile(
        name="tiny",
        cells=GRID1.cells,
        demand=np.broadcast_to(demand, (horizon, n, 3)).copy(),
        od=np.full((n, n), 1.0 / n) if od is None else od,
        supply=np.broadcast_to(supply, (n_platforms, horizon)).copy(),
        platforms=tuple(f"platform_{k + 1}" for k in range(n_platforms)),
        center=GRID1.center,
        **kwargs,
    )


def inject(market: Market, orders: list[tuple[int, int, int]], drivers: list[tuple[int, int]]):
    """Replace the waiting orders (origin, dest, type) and the fleet (platform, cell) of a
    market just reset on a profile without demand or supply."""
    orders = sorted(orders, key=lambda o: (o[0], o[2]))
    market.w_origin = np.array([o for o, _, _ in orders], dtype=np.int64)
    market.w_dest = np.array([d for _, d, _ in orders], dtype=np.int64)
    market.w_type = np.array([j for _, _, j in orders], dtype=np.int8)
    market.w_arrived = np.zeros(len(orders), dtype=np.int64)
    k = len(drivers)
    plan = SupplyPlan(
        platform=np.array([m for m, _ in drivers], dtype=np.int64),
        cell=np.array([c for _, c in drivers], dtype=np.int64),
        preference=np.linspace(0.1, 0.9, k),
        patience=np.full(k, np.inf),
        start=np.concatenate([[0], np.full(market.horizon, k)]),
        hazard=np.zeros((market.n_platforms, market.horizon)),
    )
    market.plan = plan
    market.fleet = Fleet(market.n_platforms, market.n_cells)
    market.fleet.join(plan, 0)
    return orders


# --- demand -----------------------------------------------------------------------------------


def test_demand_counts_are_poisson_with_profile_means() -> None:
    profile = synthetic_profile(radius=1, demand_scale=0.5)
    mu = profile.demand  # (96, 7, 3)
    seeds = 200
    total = np.zeros_like(mu)
    sq = np.zeros_like(mu)
    for s in range(seeds):
        counts = draw_day(profile, 96, np.random.default_rng(s)).counts
        total += counts
        sq += counts.astype(np.float64) ** 2
    # Pearson's statistic over the 2016 (t, cell, type) bins of the summed counts: chi2(K)
    # for Poisson counts (the sum over seeds is Poisson(S mu)): mean K, sd sqrt(2 K).
    k = mu.size
    chi2 = ((total - seeds * mu) ** 2 / (seeds * mu)).sum()
    assert abs(chi2 - k) < 5 * np.sqrt(2 * k), chi2 / k
    # Dispersion: the variance over seeds equals the mean (summed over bins).
    var = sq / seeds - (total / seeds) ** 2
    assert var.sum() / mu.sum() == pytest.approx(1.0, abs=0.03)
    # Per (cell, type) daily totals within 4.5 standard errors.
    daily = total.sum(axis=0) / seeds
    expected = mu.sum(axis=0)
    assert np.all(np.abs(daily - expected) < 4.5 * np.sqrt(expected / seeds))


def test_day_orders_layout() -> None:
    profile = synthetic_profile(radius=1)
    day = draw_day(profile, 10, np.random.default_rng(0))
    assert day.counts.shape == (10, 7, 3) and day.start.shape == (11,)
    np.testing.assert_array_equal(np.diff(day.start), day.counts.sum(axis=(1, 2)))
    n = len(day.origin)
    assert n == day.counts.sum() and len(day.dest) == n and len(day.otype) == n
    for t in range(10):
        s = day.interval(t)
        o, j = day.origin[s], day.otype[s].astype(np.int64)
        key = o * 3 + j - 1
        assert np.all(np.diff(key) >= 0), f"interval {t} not sorted by (origin, type)"
        np.testing.assert_array_equal(
            np.bincount(key, minlength=21).reshape(7, 3), day.counts[t], err_msg=f"t={t}"
        )
    assert set(np.unique(day.otype).tolist()) <= {1, 2, 3}
    assert np.all((day.dest >= 0) & (day.dest < 7))


def test_destinations_follow_od_rows() -> None:
    rng = np.random.default_rng(0)
    od = rng.dirichlet(np.ones(7) * 0.7, size=7)
    od[2] = 0.0
    od[2, [0, 6]] = (0.25, 0.75)  # zero-probability destinations, the first and the last cell
    profile = tiny_profile(horizon=96, demand=2.0, od=od)
    counts = np.zeros((7, 7))
    for s in range(10):
        day = draw_day(profile, 96, np.random.default_rng(s))
        np.add.at(counts, (day.origin, day.dest), 1)
    assert np.all(counts[2, 1:6] == 0)
    for o in range(7):
        n = counts[o].sum()
        expected = n * od[o]
        has = expected > 0
        assert np.all(counts[o][~has] == 0), f"origin {o}: impossible destination drawn"
        chi2 = ((counts[o][has] - expected[has]) ** 2 / expected[has]).sum()
        assert chi2 < 35, f"origin {o}: chi2 {chi2:.1f}"  # chi2(<= 6): P(> 35) < 1e-5


def test_destinations_follow_time_varying_od() -> None:
    # One-hot rows that change with the interval: at t the order of cell o goes to (o + t) % 7.
    n, horizon = 7, 5
    od = np.zeros((horizon, n, n))
    for t in range(horizon):
        od[t, np.arange(n), (np.arange(n) + t) % n] = 1.0
    profile = tiny_profile(horizon=horizon, demand=1.5, od=od)
    assert profile.od_at(3)[0, 3] == 1.0
    day = draw_day(profile, horizon, np.random.default_rng(0))
    for t in range(horizon):
        s = day.interval(t)
        assert s.stop > s.start
        np.testing.assert_array_equal(day.dest[s], (day.origin[s] + t) % n, err_msg=f"t={t}")


# --- common random numbers --------------------------------------------------------------------


def test_same_seed_same_orders_and_supply_whatever_the_actions() -> None:
    profile = beijing()
    runs = []
    for kind in ("zeros", "ones", "random"):
        market = Market(profile, horizon=40)
        market.reset(11)
        rng = np.random.default_rng({"zeros": 0, "ones": 1, "random": 2}[kind])
        arrivals, revenue = [], 0.0
        while not market.done:
            # With patience 1 the waiting orders at decision time are the interval's arrivals.
            arrivals.append(market.waiting_orders().copy())
            ratios = {"zeros": np.zeros((5, 37)), "ones": np.ones((5, 37))}.get(
                kind, rng.random((5, 37))
            )
            revenue += market.step(ratios).revenue.sum()
        runs.append((market.day, market.plan, arrivals, revenue))
    day0, plan0, arr0, _ = runs[0]
    for day, plan, arrivals, _ in runs[1:]:
        for name in ("origin", "dest", "otype", "start", "counts"):
            np.testing.assert_array_equal(getattr(day, name), getattr(day0, name), err_msg=name)
        for name in ("platform", "cell", "preference", "patience", "start", "hazard"):
            np.testing.assert_array_equal(getattr(plan, name), getattr(plan0, name), err_msg=name)
        for t, (a, b) in enumerate(zip(arrivals, arr0, strict=True)):
            np.testing.assert_array_equal(a, b, err_msg=f"waiting orders at t={t}")
            np.testing.assert_array_equal(day0.counts[t], a, err_msg=f"arrivals at t={t}")
    # ... and the actions do matter.
    assert len({round(r[3], 6) for r in runs}) == 3


def test_seed_sequence_and_int_seed_agree_and_differ_across_seeds() -> None:
    profile = synthetic_profile(radius=2)
    a, b, c = Market(profile), Market(profile), Market(profile)
    a.reset(5)
    b.reset(np.random.SeedSequence(5))
    c.reset(6)
    np.testing.assert_array_equal(a.day.origin, b.day.origin)
    np.testing.assert_array_equal(a.plan.cell, b.plan.cell)
    assert not np.array_equal(a.day.counts, c.day.counts)


# --- fares and trips --------------------------------------------------------------------------


def test_fare_schedule() -> None:
    f = Fares()
    np.testing.assert_allclose(f.standard(np.arange(4)), [0.6, 1.0, 1.4, 1.8])
    np.testing.assert_allclose(f.discount(np.arange(4)), [0.42, 0.7, 0.98, 1.26])
    assert f.standard(1) == pytest.approx(1.0)  # the paper's normalisation
    for bad in ({"base": 0.0}, {"discount_factor": 1.5}, {"type3_on_billing": "premium"}):
        with pytest.raises(ValueError):
            Fares(**bad)
    np.testing.assert_array_equal(trip_intervals(np.arange(5), 0.7), [1, 1, 2, 3, 3])
    np.testing.assert_array_equal(trip_intervals(np.arange(4), 0.5), [1, 1, 1, 2])
    np.testing.assert_array_equal(trip_intervals(np.arange(3), 0.0), [1, 1, 1])


def hand_market(**fares_kwargs) -> tuple[Market, list]:
    """Six orders, each with a driver of its own in its cell (cells 0..5):

    cell  order (dest, type)   driver (platform, option)   fare                      trip
    0     (0, 2) d = 0          (1, off)                    standard f(0) = 0.6       1
    1     (6, 1) d = 2          (0, on)                     discount 0.7 f(2) = 0.98  2
    2     (0, 3) d = 1          (0, on)                     type 3 by on: 0.7 f(1)    1
    3     (0, 3) d = 1          (1, off)                    type 3 by off: f(1) = 1   1
    4     (2, 2) d = 1          (0, on)                     type 2 by on: f(1) = 1    1
    5     (3, 1) d = 1          (1, off)                    unmatched (no on driver near:
                                                            the neighbours' drivers are busy)
    Platform 0 turns the option on everywhere (ratio 1), platform 1 off (ratio 0).
    """
    profile = tiny_profile(horizon=4, fares=Fares(**fares_kwargs))
    market = Market(profile)
    market.reset(0)
    orders = [(0, 0, 2), (1, 6, 1), (2, 0, 3), (3, 0, 3), (4, 2, 2), (5, 3, 1)]
    drivers = [(1, 0), (0, 1), (0, 2), (1, 3), (0, 4), (1, 5)]
    inject(market, orders, drivers)
    return market, drivers


RATIOS = np.vstack([np.ones(7), np.zeros(7)])


def test_fares_by_hand() -> None:
    market, _ = hand_market()
    iv = market.step(RATIOS)
    # Platform 0: 0.98 (discount) + 0.7 (discount) + 1.0 (standard) = 2.68, 1.68 discount.
    # Platform 1: 0.6 + 1.0 = 1.6, all standard.
    np.testing.assert_allclose(iv.revenue, [2.68, 1.6])
    np.testing.assert_allclose(iv.revenue_discount, [1.68, 0.0])
    np.testing.assert_allclose(iv.revenue_standard, [1.0, 1.6])
    assert iv.served.tolist() == [1, 2, 2]
    assert iv.orders.sum(axis=0).tolist() == [2, 2, 2]
    # matched[platform, driver's cell, type]
    expected = np.zeros((2, 7, 3), dtype=np.int64)
    expected[1, 0, 1] = expected[0, 1, 0] = expected[0, 2, 2] = 1
    expected[1, 3, 2] = expected[0, 4, 1] = 1
    np.testing.assert_array_equal(iv.matched, expected)
    np.testing.assert_array_equal(iv.idle[:, :, 1].sum(axis=1), [3, 0])  # option on
    np.testing.assert_array_equal(iv.online, [3, 3])


def test_type3_billing_standard_option() -> None:
    market, _ = hand_market(type3_on_billing="standard")
    iv = market.step(RATIOS)
    # The type 3 order of cell 2 (on driver) is now billed f(1) = 1.0 instead of 0.7.
    np.testing.assert_allclose(iv.revenue, [2.98, 1.6])
    np.testing.assert_allclose(iv.revenue_discount, [0.98, 0.0])


def test_trips_make_drivers_busy_and_move_them() -> None:
    market, _ = hand_market()
    market.step(RATIOS)
    fleet = market.fleet  # drivers in injection order (none left: patience is infinite)
    # Drivers of cells 0..4 moved to the destinations 0, 6, 0, 0, 2; cell 5's stayed.
    np.testing.assert_array_equal(fleet.cell, [0, 6, 0, 0, 2, 5])
    # Busy until t + trip: 1, 2, 1, 1, 1; the unmatched driver is idle (0).
    np.testing.assert_array_equal(fleet.busy_until, [1, 2, 1, 1, 1, 0])
    np.testing.assert_allclose(fleet.earnings, [0.6, 0.98, 0.7, 1.0, 1.0, 0.0])
    # At t = 1 all but the driver on the distance-2 trip are idle again, at their destination.
    np.testing.assert_array_equal(market.fleet.idle(1), [0, 2, 3, 4, 5])
    assert market.idle_counts()[:, :, :].sum() == 5
    assert market.waiting_orders().sum() == 0  # patience 1: the unmatched order expired
    market.step(RATIOS)
    np.testing.assert_array_equal(market.fleet.idle(2), np.arange(6))


class Recorder:
    """Wraps a market's matcher and ``_advance`` to record what each interval did."""

    def __init__(self, market: Market) -> None:
        self.market = market
        self.records: list[dict] = []
        inner_match, inner_advance = market.matcher.match, market._advance

        def match(origin, otype, driver_cell, driver_on, rng, **counts):
            o_idx, d_local = inner_match(origin, otype, driver_cell, driver_on, rng, **counts)
            m = market
            idle = m.fleet.idle(m.t)
            self.records.append(
                {
                    "t": m.t,
                    "origin": m.w_origin[o_idx].copy(),
                    "dest": m.w_dest[o_idx].copy(),
                    "otype": m.w_type[o_idx].astype(np.int64),
                    "arrived": m.w_arrived.copy(),
                    "w_origin": m.w_origin.copy(),
                    "w_type": m.w_type.copy(),
                    "o_idx": o_idx.copy(),
                    "driver": idle[d_local],
                    "on": driver_on[d_local].copy(),
                    "platform": m.fleet.platform[idle[d_local]].copy(),
                    "cell": driver_cell[d_local].copy(),
                    "earnings_before": m.fleet.earnings.copy(),
                    "ids_before": m.fleet.preference.copy(),
                }
            )
            return o_idx, d_local

        def advance(keep):
            rec = self.records[-1]
            f = market.fleet
            rec["earnings_after"] = f.earnings.copy()
            rec["cell_after"] = f.cell[rec["driver"]].copy()
            rec["busy_until"] = f.busy_until[rec["driver"]].copy()
            rec["busy_ids"] = f.preference[f.busy_until > market.t + 1].copy()
            inner_advance(keep)
            rec["ids_after"] = market.fleet.preference.copy()

        market.matcher.match = match
        market._advance = advance


@pytest.mark.parametrize(
    "profile_name, patience, billing",
    [
        ("beijing", 1, "discount"),
        ("synthetic_r2", 2, "standard"),
        ("beijing_scarce", 3, "discount"),
    ],
)
def test_whole_day_revenue_equals_sum_of_fares(profile_name, patience, billing) -> None:
    """Recompute each interval's figures from the matched pairs (SPEC section 4)."""
    if profile_name == "beijing":
        profile = beijing()
    elif profile_name == "synthetic_r2":
        profile = synthetic_profile(radius=2, supply_scale=2.0)
    else:
        profile = synthetic_profile(radius=3, supply_scale=0.4, demand_scale=1.5)
    fares = Fares(type3_on_billing=billing)
    market = Market(profile, fares=fares, patience=patience)
    rec = Recorder(market)
    market.reset(3)
    rng = np.random.default_rng(0)
    P, n = market.n_platforms, market.n_cells
    dist = market.grid.distance
    total_matches = 0
    while not market.done:
        iv = market.step(rng.random((P, n)))
        r = rec.records[-1]
        d = dist[r["origin"], r["dest"]]
        discounted = (r["otype"] == 1) | ((r["otype"] == 3) & r["on"] & (billing == "discount"))
        fare = (0.6 + 0.4 * d) * np.where(discounted, 0.7, 1.0)
        msg = f"t={iv.t}"
        for m in range(P):
            mine = r["platform"] == m
            assert iv.revenue[m] == pytest.approx(fare[mine].sum(), abs=1e-9), msg
            assert iv.revenue_discount[m] == pytest.approx(fare[mine & discounted].sum(), abs=1e-9)
        expected = np.zeros((P, n, 3), dtype=np.int64)
        np.add.at(expected, (r["platform"], r["cell"], r["otype"] - 1), 1)
        np.testing.assert_array_equal(iv.matched, expected, err_msg=msg)
        np.testing.assert_array_equal(iv.served, np.bincount(r["otype"] - 1, minlength=3))
        # Type 1 always on option-on drivers; drivers within one cell of the order.
        assert np.all(r["on"][r["otype"] == 1]), msg
        assert np.all(dist[r["origin"], r["cell"]] <= 1), msg
        # Each driver earned its fare, moved to the destination, is busy for trip(d).
        delta = r["earnings_after"] - r["earnings_before"]
        np.testing.assert_allclose(delta[r["driver"]], fare, err_msg=msg)
        delta[r["driver"]] = 0.0
        assert np.all(delta == 0), msg
        np.testing.assert_array_equal(r["cell_after"], r["dest"], err_msg=msg)
        np.testing.assert_array_equal(
            r["busy_until"], iv.t + np.maximum(1, np.ceil(0.7 * d - 1e-9)), err_msg=msg
        )
        total_matches += len(fare)
    assert total_matches > 500


def test_drivers_conserved_across_a_day() -> None:
    """online = initial + joined - left, every driver followed by its identity; busy drivers
    never go offline; a driver's fields stay its own."""
    profile = beijing()
    market = Market(profile)
    rec = Recorder(market)
    market.reset(4)
    plan = market.plan
    assert len(np.unique(plan.preference)) == len(plan.preference)  # usable as an identity
    by_id = {x: k for k, x in enumerate(plan.preference.tolist())}
    rng = np.random.default_rng(1)
    left_total = 0
    while not market.done:
        t = market.t
        iv = market.step(rng.random((5, 37)))
        r = rec.records[-1]
        online = plan.platform[[by_id[x] for x in r["ids_before"].tolist()]]
        np.testing.assert_array_equal(iv.online, np.bincount(online, minlength=5))
        before, after = set(r["ids_before"].tolist()), set(r["ids_after"].tolist())
        arriving = slice(plan.start[t + 1], plan.start[min(t + 2, market.horizon)])
        joined = set(plan.preference[arriving].tolist())
        assert joined.isdisjoint(before)
        left = before - after
        assert after == (before - left) | joined, f"t={t}: a driver appeared from nowhere"
        assert left.isdisjoint(r["busy_ids"].tolist()), f"t={t}: a busy driver went offline"
        left_total += len(left)
        assert len(after) == plan.start[min(t + 2, market.horizon)] - left_total, f"t={t}"
        # Fields still belong to their driver.
        k = np.array([by_id[x] for x in market.fleet.preference.tolist()], dtype=np.int64)
        np.testing.assert_array_equal(market.fleet.platform, plan.platform[k], err_msg=f"t={t}")
        np.testing.assert_array_equal(market.fleet.patience, plan.patience[k], err_msg=f"t={t}")
    assert left_total > 20  # the offline process did something


def test_offline_law_applies_between_t_and_t_plus_1() -> None:
    """n = 40, 40, 20, 20, 10: p = 0, 0.5, 0, 0.5 for the transitions 0->1, 1->2, 2->3, 3->4.
    No orders, so every driver is idle: nobody leaves 0->1 or 2->3, half leave 1->2 and 3->4."""
    profile = tiny_profile(
        horizon=5, supply=np.array([[40.0, 40.0, 20.0, 20.0, 10.0]]), n_platforms=1
    )
    seeds = 300
    online = np.zeros((seeds, 5))
    for s in range(seeds):
        market = Market(profile)
        market.reset(s)
        for t in range(5):
            online[s, t] = market.step(np.zeros((1, 7))).online[0]
    assert np.all(online[:, 0] == 40) and np.all(online[:, 1] == 40)
    np.testing.assert_array_equal(online[:, 3], online[:, 2])
    assert online[:, 2].mean() == pytest.approx(20.0, abs=4.5 * np.sqrt(10 / seeds))
    assert online[:, 4].mean() == pytest.approx(10.0, abs=4.5 * np.sqrt(7.5 / seeds))


# --- expiry -----------------------------------------------------------------------------------


@pytest.mark.parametrize("patience", [1, 2, 3])
def test_expired_orders_without_drivers(patience: int) -> None:
    # No drivers: nothing is matched, and at decision time t the orders waiting are the
    # arrivals of the last `patience` intervals.
    horizon = 8
    market = Market(tiny_profile(horizon=horizon, demand=0.8), patience=patience)
    market.reset(2)
    counts = market.day.counts
    for t in range(horizon):
        expected = counts[max(0, t - patience + 1) : t + 1].sum(axis=0)
        np.testing.assert_array_equal(market.waiting_orders(), expected, err_msg=f"t={t}")
        assert np.all(t - market.w_arrived < patience)
        iv = market.step(np.zeros((N_PLATFORMS, 7)))
        assert iv.served.sum() == 0
    assert counts.sum() > 20


def test_carried_over_orders_are_served_first() -> None:
    """Patience 3 on a market short of drivers: orders wait, queues stay sorted by (cell,
    type) with the oldest first, and the matcher serves the oldest first."""
    profile = synthetic_profile(radius=2, supply_scale=0.3, demand_scale=2.0)
    market = Market(profile, patience=3)
    rec = Recorder(market)
    market.reset(0)
    carried = 0
    rng = np.random.default_rng(0)
    while not market.done:
        market.step(rng.random((5, 19)))
        r = rec.records[-1]
        key = r["w_origin"] * 3 + r["w_type"].astype(np.int64)
        assert np.all(np.diff(key) >= 0), f"t={r['t']}: queue not sorted by (cell, type)"
        same = np.diff(key) == 0
        assert np.all(np.diff(r["arrived"])[same] >= 0), f"t={r['t']}: older orders not first"
        served = np.zeros(len(key), dtype=bool)
        served[r["o_idx"]] = True
        for g in np.unique(key):
            grp = key == g
            if served[grp].any() and (~served[grp]).any():
                assert r["arrived"][grp & served].max() <= r["arrived"][grp & ~served].min()
        carried += int((r["arrived"] < r["t"]).sum())
    assert carried > 100


def test_patience_one_vs_two_with_scarce_drivers() -> None:
    profile = synthetic_profile(radius=2, supply_scale=0.3, demand_scale=2.0)
    waiting = {}
    for patience in (1, 2):
        market = Market(profile, horizon=30, patience=patience)
        market.reset(9)
        w = []
        while not market.done:
            w.append(market.waiting_orders().sum())
            market.step(np.full((5, 19), 0.5))
        waiting[patience] = np.array(w)
        if patience == 1:
            np.testing.assert_array_equal(waiting[1], market.day.counts[:30].sum(axis=(1, 2)))
    assert np.all(waiting[2] >= waiting[1]) and waiting[2].sum() > waiting[1].sum()


# --- validation and market-wide figures --------------------------------------------------------


def test_market_validation() -> None:
    profile = tiny_profile(horizon=4)
    with pytest.raises(ValueError, match="patience"):
        Market(profile, patience=0)
    with pytest.raises(ValueError, match="horizon"):
        Market(profile, horizon=5)
    with pytest.raises(ValueError, match="unknown matching rule"):
        Market(profile, matching="nearest")
    market = Market(profile, horizon=2)
    market.reset(0)
    market.step(np.zeros((2, 7)))
    market.step(np.zeros((2, 7)))
    assert market.done
    with pytest.raises(RuntimeError):
        market.step(np.zeros((2, 7)))


def test_gini() -> None:
    assert gini(np.array([])) == 0.0
    assert gini(np.zeros(4)) == 0.0
    assert gini(np.full(5, 3.0)) == pytest.approx(0.0)
    assert gini(np.array([0.0, 0.0, 0.0, 1.0])) == pytest.approx(0.75)  # (n - 1) / n
    # Mean absolute difference / (2 mean): values 1, 2, 3 -> (8/9) / 4 = 2/9.
    assert gini(np.array([3.0, 1.0, 2.0])) == pytest.approx(2 / 9)


def test_earnings_by_option() -> None:
    market, _ = hand_market()
    market.step(RATIOS)
    on, off = market.earnings_by_option()
    # Option on: platform 0's drivers (0.98, 0.7, 1.0); off: platform 1's (0.6, 1.0, 0).
    assert on == pytest.approx((0.98 + 0.7 + 1.0) / 3)
    assert off == pytest.approx(1.6 / 3)
    assert market.earnings_gini() == pytest.approx(gini(market.fleet.earnings))
