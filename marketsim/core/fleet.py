"""The drivers of every platform, as arrays over drivers (SPEC section 3).

Drivers come online and go offline following each platform's mean online count n[m, t]:
between t and t + 1, Poisson(max(0, n[m,t+1] - n[m,t])) new drivers appear, uniformly over
cells, and each idle driver goes offline with probability max(0, (n[m,t] - n[m,t+1]) / n[m,t])
(the paper's section 6.2). Busy drivers finish their trip first: the drivers exposed to going
offline between t and t + 1 are those free at t + 1, which includes a driver whose trip ends
exactly then (a one-interval trip taken at t).

All supply randomness is drawn when the day starts (``draw_supply``), from the supply
generator alone: the initial fleet, the new drivers of each interval, each driver's preference
for discount orders and an Exp(1) "patience" per driver. A driver goes offline once the summed
hazard -log(1 - p(t)) of the intervals in which it stood idle exceeds its patience, which is the
same law as an independent Bernoulli(p(t)) draw per idle interval. Policies run with one seed
therefore face the same drivers, whatever they do (common random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marketsim.core.profiles import Profile


@dataclass(frozen=True)
class SupplyPlan:
    """The day's drivers, drawn up front. Drivers joining at interval t are
    ``start[t]:start[t + 1]`` (t = 0 is the initial fleet)."""

    platform: np.ndarray
    cell: np.ndarray
    preference: np.ndarray
    patience: np.ndarray
    start: np.ndarray
    hazard: np.ndarray  # (n_platforms, T) offline hazard of an idle driver between t and t+1


def offline_probability(supply: np.ndarray) -> np.ndarray:
    """p[m, t] = max(0, (n[m,t] - n[m,t+1]) / n[m,t]), 0 for the last interval."""
    now, nxt = supply[:, :-1], supply[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(now > 0, np.maximum(0.0, (now - nxt) / now), 0.0)
    return np.concatenate([p, np.zeros((supply.shape[0], 1))], axis=1)


def draw_supply(profile: Profile, horizon: int, rng: np.random.Generator) -> SupplyPlan:
    """Draw the day's drivers for intervals 0 .. horizon-1."""
    supply = profile.supply[:, :horizon]
    n_platforms = supply.shape[0]
    joins = np.zeros((horizon, n_platforms), dtype=np.int64)
    joins[0] = np.rint(supply[:, 0]).astype(np.int64)  # the initial fleet is n[m, 0]
    if horizon > 1:
        growth = np.maximum(0.0, supply[:, 1:] - supply[:, :-1]).T  # (T-1, m)
        joins[1:] = rng.poisson(growth)
    total = int(joins.sum())
    platform = np.repeat(np.tile(np.arange(n_platforms), horizon), joins.reshape(-1))
    cell = rng.integers(0, profile.n_cells, size=total)
    preference = rng.random(total)
    patience = rng.exponential(1.0, size=total)
    start = np.zeros(horizon + 1, dtype=np.int64)
    np.cumsum(joins.sum(axis=1), out=start[1:])
    with np.errstate(divide="ignore"):
        hazard = -np.log1p(-offline_probability(supply))
    return SupplyPlan(platform, cell, preference, patience, start, hazard)


class Fleet:
    """Online drivers. Each attribute is an array with one entry per driver.

    Attributes:
        platform: platform index.
        cell: current cell (for a busy driver: the trip's destination).
        preference: fixed preference for discount orders, in [0, 1).
        busy_until: first interval at which the driver is idle again.
        option_on: the discount option, as set by the platform's last action.
        earnings: fares earned today.
        exposure: summed offline hazard while idle (compared with ``patience``).
        patience: Exp(1) threshold of the offline process.
    """

    FIELDS = (
        "platform",
        "cell",
        "preference",
        "busy_until",
        "option_on",
        "earnings",
        "exposure",
        "patience",
    )

    def __init__(self, n_platforms: int, n_cells: int) -> None:
        self.n_platforms = n_platforms
        self.n_cells = n_cells
        self.platform = np.zeros(0, dtype=np.int64)
        self.cell = np.zeros(0, dtype=np.int64)
        self.preference = np.zeros(0)
        self.busy_until = np.zeros(0, dtype=np.int64)
        self.option_on = np.zeros(0, dtype=bool)
        self.earnings = np.zeros(0)
        self.exposure = np.zeros(0)
        self.patience = np.zeros(0)

    def __len__(self) -> int:
        return len(self.platform)

    def join(self, plan: SupplyPlan, t: int) -> None:
        """Bring the drivers planned for interval t online, idle, with the option off."""
        s = slice(int(plan.start[t]), int(plan.start[t + 1]))
        k = s.stop - s.start
        if k == 0:
            return
        self.platform = np.concatenate([self.platform, plan.platform[s]])
        self.cell = np.concatenate([self.cell, plan.cell[s]])
        self.preference = np.concatenate([self.preference, plan.preference[s]])
        self.busy_until = np.concatenate([self.busy_until, np.full(k, t, dtype=np.int64)])
        self.option_on = np.concatenate([self.option_on, np.zeros(k, dtype=bool)])
        self.earnings = np.concatenate([self.earnings, np.zeros(k)])
        self.exposure = np.concatenate([self.exposure, np.zeros(k)])
        self.patience = np.concatenate([self.patience, plan.patience[s]])

    def idle(self, t: int) -> np.ndarray:
        """Indices of the drivers idle at interval t."""
        return (self.busy_until <= t).nonzero()[0]

    def go_offline(self, hazard: np.ndarray, t_next: int) -> int:
        """Idle drivers (free by ``t_next``) accumulate ``hazard[platform]``; those whose
        exposure passes their patience leave. Returns how many left."""
        free = self.busy_until <= t_next
        # (Adding 0.0 leaves the busy drivers' exposure exactly as it was.)
        self.exposure += np.where(free, hazard[self.platform], 0.0)
        leave = free & (self.exposure >= self.patience)
        n_leave = np.count_nonzero(leave)
        if n_leave:
            keep = ~leave
            for name in self.FIELDS:
                setattr(self, name, getattr(self, name)[keep])
        return n_leave

    def set_options(
        self,
        idle: np.ndarray,
        ratios: np.ndarray,
        rng: np.random.Generator,
        group: np.ndarray | None = None,
    ) -> np.ndarray:
        """Apply the platforms' actions to the idle drivers (SPEC section 3).

        In each (platform, cell) with k idle drivers the option goes on for the
        round(a * k) drivers of highest preference, with stochastic rounding so that the
        expected count is a * k, and off for the rest.

        Args:
            idle: indices of the idle drivers.
            ratios: (n_platforms, n_cells) proportions in [0, 1].
            group: platform * n_cells + cell of each idle driver, if the caller has it.

        Returns:
            (n_platforms, n_cells, 2) the idle drivers per cell with the option (off, on)
            after the change, as ``counts(idle)`` would count them.
        """
        if idle.size == 0:
            return np.zeros((self.n_platforms, self.n_cells, 2), dtype=np.int64)
        n_groups = self.n_platforms * self.n_cells
        if group is None:
            group = self.platform[idle] * self.n_cells + self.cell[idle]
        # Key in (group - 1, group]: sorting it orders by group, then by preference descending.
        order = np.argsort(group - self.preference[idle])
        g_sorted = group[order]
        size = np.bincount(group, minlength=n_groups)
        n_on = np.floor(ratios.reshape(-1) * size + rng.random(n_groups))
        # The driver at sorted position i has rank i - first[g] in its group g, which starts at
        # position first[g]; it goes on if that rank is below n_on[g], i.e. i < first[g] + n_on[g].
        first = np.add.accumulate(size) - size  # (np.cumsum, without its wrapper's overhead)
        on = np.arange(idle.size) < (first + n_on)[g_sorted]
        self.option_on[idle[order]] = on
        counts = np.bincount(g_sorted * 2 + on, minlength=n_groups * 2)
        return counts.reshape(self.n_platforms, self.n_cells, 2)

    def counts(self, idx: np.ndarray, by_option: bool = True) -> np.ndarray:
        """Drivers ``idx`` counted per (platform, cell[, option]) as an int array."""
        p, c = self.platform[idx], self.cell[idx]
        if not by_option:
            key = p * self.n_cells + c
            return np.bincount(key, minlength=self.n_platforms * self.n_cells).reshape(
                self.n_platforms, self.n_cells
            )
        key = (p * self.n_cells + c) * 2 + self.option_on[idx]
        return np.bincount(key, minlength=self.n_platforms * self.n_cells * 2).reshape(
            self.n_platforms, self.n_cells, 2
        )
