"""One day of the market, interval by interval, in the paper's order (section 6.1).

At decision time of interval t the interval's orders have arrived and drivers have come online
or gone offline. ``Market.step(ratios)`` then:

1. sets each platform's discount option on its idle drivers (``Fleet.set_options``);
2. lets the integrator match waiting orders with idle drivers (``integrator``);
3. bills the trips, makes the matched drivers busy and moves them to the destinations;
4. expires orders that waited ``patience`` intervals;
5. moves to t + 1: idle drivers may go offline, new drivers come online, new orders arrive.

Randomness: three generators spawned from the episode seed, for demand, supply and matching
(SPEC section 3). Demand and supply are drawn for the whole day at ``reset``, so the orders and
the drivers of a seed do not depend on the policies.

This module knows nothing of reinforcement learning; ``marketsim.env`` wraps it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marketsim.core.demand import DayOrders, draw_day
from marketsim.core.fares import Fares, trip_intervals
from marketsim.core.fleet import Fleet, SupplyPlan, draw_supply
from marketsim.core.integrator import Matcher, make_matcher
from marketsim.core.profiles import N_TYPES, Profile


@dataclass(frozen=True)
class Interval:
    """What happened in one interval. Arrays are per platform unless said otherwise.

    Attributes:
        t: the interval.
        idle: (P, n, 2) idle drivers per cell with the option (off, on) after the action.
        online: (P,) online drivers (idle or busy) at decision time.
        orders: (n, 3) orders waiting per cell and type at decision time (market-wide).
        served: (3,) orders served per type (market-wide).
        matched: (P, n, 3) matches per platform, driver's cell and order type.
        revenue: (P,) fares earned.
        revenue_discount: (P,) the part billed as Discount Express.
        revenue_by_cell: (P, n) the fares per platform and the cell its driver was matched in
            (each row sums to ``revenue`` up to rounding): the per-grid matching results that
            a platform learns per-cell credit from (paper section 4.1, b_{i,t}).
    """

    t: int
    idle: np.ndarray
    online: np.ndarray
    orders: np.ndarray
    served: np.ndarray
    matched: np.ndarray
    revenue: np.ndarray
    revenue_discount: np.ndarray
    revenue_by_cell: np.ndarray

    @property
    def revenue_standard(self) -> np.ndarray:
        return self.revenue - self.revenue_discount


class Market:
    """The market core: fleet, orders and the integrator over one day.

    Args:
        profile: the market's inputs.
        horizon: intervals per day (default: the profile's).
        matching: name of the integrator's rule.
        fares: fare schedule (default: the profile's).
        patience: intervals an unmatched order waits before it expires (1: it expires at the
            end of the interval in which it arrived).
    """

    def __init__(
        self,
        profile: Profile,
        horizon: int | None = None,
        matching: str = "priority",
        fares: Fares | None = None,
        patience: int = 1,
    ) -> None:
        self.profile = profile
        self.grid = profile.grid
        self.horizon = profile.n_intervals if horizon is None else int(horizon)
        if not 1 <= self.horizon <= profile.n_intervals:
            raise ValueError(f"horizon must lie in [1, {profile.n_intervals}], got {self.horizon}")
        if patience < 1:
            raise ValueError(f"patience must be >= 1, got {patience}")
        self.patience = int(patience)
        self.fares = fares or profile.fares
        self.matcher: Matcher = make_matcher(matching, self.grid)
        self.n_platforms = profile.n_platforms
        self.n_cells = profile.n_cells
        self._type3_discount = self.fares.type3_on_billing == "discount"
        self._distance = self.grid.distance
        # Per grid distance: a trip's Standard and Discount fares and how many intervals it
        # keeps the driver busy.
        distances = np.arange(self._distance.max() + 1)
        self._standard = self.fares.standard(distances)
        self._discount = self._standard * self.fares.discount_factor
        self._trip = trip_intervals(distances, profile.trip_per_distance)
        # A trip's billing, by type index (0..2) * 2 + the driver's option: Discount for a
        # type 1 order, and for a type 3 order taken with the option on if the fares say so.
        self._discounted = np.array(
            [True, True, False, False, False, self._type3_discount], dtype=bool
        )
        # Fares by billing (Standard, Discount) * the distances' count + distance.
        self._fare = np.concatenate([self._standard, self._discount])
        self.t = 0
        self.fleet = Fleet(self.n_platforms, self.n_cells)
        self._now = _NowCache()

    # -- episode -------------------------------------------------------------------------------

    def reset(self, seed: int | np.random.SeedSequence | None) -> None:
        """Start a day. The same seed gives the same orders, drivers and tie-breaks."""
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        demand_ss, supply_ss, match_ss = ss.spawn(3)
        self.rng_demand = np.random.default_rng(demand_ss)
        self.rng_supply = np.random.default_rng(supply_ss)
        self.rng_match = np.random.default_rng(match_ss)
        self.day: DayOrders = draw_day(self.profile, self.horizon, self.rng_demand)
        self.plan: SupplyPlan = draw_supply(self.profile, self.horizon, self.rng_supply)
        self.fleet = Fleet(self.n_platforms, self.n_cells)
        self.fleet.join(self.plan, 0)
        self.t = 0
        s = self.day.interval(0)
        self.w_origin = self.day.origin[s]
        self.w_dest = self.day.dest[s]
        self.w_type = self.day.otype[s]
        self.w_arrived = np.zeros(s.stop - s.start, dtype=np.int64)
        self._now = _NowCache()

    @property
    def done(self) -> bool:
        return self.t >= self.horizon

    def waiting_orders(self) -> np.ndarray:
        """(n, 3) orders waiting per cell and type (read-only)."""
        now = self._now
        if now.orders_t != self.t:
            key = self.w_origin * N_TYPES + (self.w_type - 1)
            counts = np.bincount(key, minlength=self.n_cells * N_TYPES)
            now.orders = counts.reshape(self.n_cells, N_TYPES)
            now.orders.flags.writeable = False
            now.orders_t = self.t
        return now.orders

    def idle_drivers(self) -> np.ndarray:
        """Fleet indices of the drivers idle now (read-only)."""
        now = self._now
        if now.idle_t != self.t:
            now.idle = self.fleet.idle(self.t)
            now.idle.flags.writeable = False
            now.idle_t = self.t
        return now.idle

    def idle_groups(self) -> tuple[np.ndarray, np.ndarray]:
        """(group, cell) of the drivers idle now, in ``idle_drivers`` order: group is
        platform * n_cells + cell (read-only). The observation and the step both need them."""
        now = self._now
        if now.group_t != self.t:
            idle = self.idle_drivers()
            now.cell = self.fleet.cell[idle]
            now.group = self.fleet.platform[idle] * self.n_cells + now.cell
            now.cell.flags.writeable = now.group.flags.writeable = False
            now.group_t = self.t
        return now.group, now.cell

    def idle_counts(self) -> np.ndarray:
        """(P, n, 2) idle drivers per platform, cell and option (off, on)."""
        group, _ = self.idle_groups()
        key = group * 2 + self.fleet.option_on[self.idle_drivers()]
        counts = np.bincount(key, minlength=self.n_platforms * self.n_cells * 2)
        return counts.reshape(self.n_platforms, self.n_cells, 2)

    # -- one interval --------------------------------------------------------------------------

    def step(self, ratios: np.ndarray) -> Interval:
        """Run interval t with the platforms' discount ratios (P, n) and move to t + 1."""
        if self.done:
            raise RuntimeError("the day is over; call reset()")
        t = self.t
        fleet = self.fleet
        P, n = self.n_platforms, self.n_cells

        idle = self.idle_drivers()
        group, cell = self.idle_groups()
        idle_counts = fleet.set_options(idle, ratios, self.rng_match, group=group)
        online = np.bincount(fleet.platform, minlength=P)
        orders = self.waiting_orders()

        o_idx, d_local = self.matcher.match(
            self.w_origin,
            self.w_type,
            cell,
            fleet.option_on[idle],
            self.rng_match,
            order_counts=orders,
        )
        drv = idle[d_local]
        dest = self.w_dest[o_idx]
        dist = self._distance[self.w_origin[o_idx], dest]
        type_index = self.w_type[o_idx].astype(np.int64) - 1  # 0, 1, 2 for types 1, 2, 3
        discounted = self._discounted[type_index * 2 + fleet.option_on[drv]]
        fare = self._fare[discounted * self._standard.size + dist]
        plat = fleet.platform[drv]
        revenue = np.bincount(plat, weights=fare, minlength=P)
        revenue_discount = np.bincount(plat, weights=fare * discounted, minlength=P)
        plat_cell = plat * n + fleet.cell[drv]
        revenue_by_cell = np.bincount(plat_cell, weights=fare, minlength=P * n).reshape(P, n)
        key = plat_cell * N_TYPES + type_index
        matched = np.bincount(key, minlength=P * n * N_TYPES).reshape(P, n, N_TYPES)
        served = np.bincount(type_index, minlength=N_TYPES)

        fleet.earnings[drv] += fare
        fleet.cell[drv] = dest
        fleet.busy_until[drv] = t + self._trip[dist]

        # Orders left unmatched wait until their patience runs out (with a patience of one
        # interval every order expires now: no test needed).
        if self.patience > 1:
            keep = self.w_arrived + self.patience > t + 1
            keep[o_idx] = False
        else:
            keep = None
        self._advance(keep)

        return Interval(
            t=t,
            idle=idle_counts,
            online=online,
            orders=orders,
            served=served,
            matched=matched,
            revenue=revenue,
            revenue_discount=revenue_discount,
            revenue_by_cell=revenue_by_cell,
        )

    def _advance(self, keep: np.ndarray | None) -> None:
        """Move to the next interval: supply changes, new orders arrive. ``keep`` marks the
        waiting orders that wait on (None: none)."""
        t_next = self.t + 1
        self.t = t_next
        if t_next >= self.horizon:
            return
        self.fleet.go_offline(self.plan.hazard[:, t_next - 1], t_next)
        self.fleet.join(self.plan, t_next)
        s = self.day.interval(t_next)
        new = s.stop - s.start
        if keep is not None and keep.any():
            origin = np.concatenate([self.w_origin[keep], self.day.origin[s]])
            otype = np.concatenate([self.w_type[keep], self.day.otype[s]])
            dest = np.concatenate([self.w_dest[keep], self.day.dest[s]])
            arrived = np.concatenate([self.w_arrived[keep], np.full(new, t_next)])
            # Group by (cell, type); the stable sort keeps older orders first in each group.
            order = np.argsort(origin * N_TYPES + otype, kind="stable")
            self.w_origin, self.w_type = origin[order], otype[order]
            self.w_dest, self.w_arrived = dest[order], arrived[order]
        else:
            self.w_origin = self.day.origin[s]
            self.w_type = self.day.otype[s]
            self.w_dest = self.day.dest[s]
            self.w_arrived = np.full(new, t_next, dtype=np.int64)

    # -- market-wide figures -------------------------------------------------------------------

    def earnings_gini(self) -> float:
        """Gini coefficient of today's earnings over the drivers online now."""
        return gini(self.fleet.earnings)

    def earnings_by_option(self) -> tuple[float, float]:
        """Mean earnings today of online drivers with the option on, and off (nan if none)."""
        on = self.fleet.option_on
        total_off, total_on = np.bincount(on, weights=self.fleet.earnings, minlength=2).tolist()
        count_on = int(np.count_nonzero(on))
        count_off = on.size - count_on
        mean_off = total_off / count_off if count_off else float("nan")
        mean_on = total_on / count_on if count_on else float("nan")
        return mean_on, mean_off


class _NowCache:
    """What ``Market`` counted at interval ``*_t`` (-1: nothing yet). The observation and the
    step of an interval both need the idle drivers (their indices, groups and cells) and the
    waiting orders, which change only when the market moves on (``_advance``) or a day starts
    (``reset``, a new cache)."""

    __slots__ = ("cell", "group", "group_t", "idle", "idle_t", "orders", "orders_t")

    def __init__(self) -> None:
        self.idle_t = self.orders_t = self.group_t = -1
        self.idle = self.orders = self.group = self.cell = np.zeros(0, dtype=np.int64)


def gini(values: np.ndarray) -> float:
    """Gini coefficient of non-negative values (0: all equal; 0 for an empty or zero set)."""
    x = np.array(values, dtype=np.float64)  # a copy, sorted in place
    x.sort()
    n = x.size
    total = float(np.add.reduce(x)) if n else 0.0
    if total <= 0:
        return 0.0
    # G = sum_i (2i - n - 1) x_(i) / (n sum x), i = 1..n over the sorted values.
    return float(np.dot(np.arange(1 - n, n, 2, dtype=np.float64), x) / (n * total))
