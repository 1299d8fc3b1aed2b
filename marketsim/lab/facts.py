"""Measure the stylised facts of SPEC section 6 on a profile (default: the built-in ``beijing``).

Every measurement plays paired days (``marketsim.lab.focal_days``): the focal platform
(``platform_1``) against the others at a constant discount ratio of 0.3, on common seeds.
The bars each fact must clear and the days ``tests/test_facts.py`` asserts it on are named
here, so the test and ``docs/model.md`` (``tools/make_model_figures.py``, which also draws the
measurements below the facts) state the same ones:

- ``type_shares``: realised shares of the three order types (fact 1);
- ``match_rate``: the focal platform's idle-driver match rate when it always accepts (fact 2);
- ``constant_ratio_sweep``: daily revenue for constant ratios 0, 0.1, ..., 1 (fact 3);
- ``threshold_gain``: the ``threshold`` rule against always-accept, paired (fact 4);
- ``hourly_shapes`` and ``sparse_fleet``: peaks of demand and supply, and how thinly the
  smallest fleet covers the cells (fact 5);
- ``platform_density``: how many idle drivers each platform holds in a cell (fact 6);
- ``per_cell_day``, ``ring_type_mix`` and ``threshold_by_ring``: where the orders, the idle
  drivers, the order types and the threshold rule's ratios are (the model page's maps).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marketsim.core.market import Market
from marketsim.core.profiles import Profile
from marketsim.core.profiles import get as get_profile
from marketsim.lab.focal_days import (  # noqa: F401  (Paired, mean_ci: the facts' statistics)
    FOCAL,
    RIVALS_RATIO,
    Paired,
    Policy,
    focal_day,
    make_threshold,
    mean_ci,
    paired,
    run_seeds,
)

RATIOS = tuple(round(0.1 * k, 1) for k in range(11))
DISCOUNT_TARGET = 0.837  # fact 1: share of orders requesting Discount Express (types 1 and 3)
MATCH_RATE_RANGE = (0.72, 0.85)  # fact 2
SWEEP_MIN_T = 3.0  # fact 3: t of 1.0 against each other constant ratio, over SWEEP_SEEDS
NEIGHBOUR_MIN_T = 5.0  # fact 3: t of 1.0 against 0.9 and 0.8 over NEIGHBOUR_SEEDS (and slow)
MIN_THRESHOLD_GAIN = 0.02  # fact 4
NIGHT_HOURS = (1, 5)  # fact 4: the night the threshold rule's ratios are near 1 in
ZERO_OR_ONE_MIN = 0.5  # fact 5: "many" cells hold 0 or 1 of platform_5's idle drivers
MIN_DAILY_ORDERS = 10_000  # fact 6: "tens of thousands of orders a day"

# The days tests/test_facts.py asserts the facts on (docs/model.md measures on more).
TEST_SEEDS = range(10)  # facts 1, 2, 5 and 6
SWEEP_SEEDS = range(10)  # fact 3: every constant ratio (all but 0.9 are far below 1.0)
NEIGHBOUR_SEEDS = range(40)  # fact 3: 1.0 against 0.9 and 0.8, close, so 40 paired days
THRESHOLD_SEEDS = range(20)  # fact 4
SLOW_SWEEP_SEEDS = range(200)  # fact 3 over many days (marked slow)


# --- fact 1: order types ----------------------------------------------------------------------


def type_shares(profile: str | Profile = "beijing", seeds: Sequence[int] = range(10)) -> np.ndarray:
    """Realised shares of order types 1, 2, 3 over the days of ``seeds`` (orders arrive
    independently of the policies, so no policy is needed)."""
    m = Market(get_profile(profile))
    counts = np.zeros(3)
    for s in seeds:
        m.reset(int(s))
        counts += m.day.counts.sum(axis=(0, 1))
    return counts / counts.sum()


def expected_type_shares(profile: str | Profile = "beijing") -> np.ndarray:
    """The profile's mean shares of order types 1, 2, 3."""
    d = get_profile(profile).demand.sum(axis=(0, 1))
    return d / d.sum()


# --- fact 2: match rate -----------------------------------------------------------------------


def match_rate(
    profile: str | Profile = "beijing",
    seeds: Sequence[int] = range(10),
    policy: Policy = 1.0,
    rivals_ratio: float = RIVALS_RATIO,
) -> np.ndarray:
    """Per seed, the focal platform's idle-driver match rate over the day (matched idle
    drivers / idle drivers, each summed over the intervals), by default always accepting."""
    days = run_seeds(profile, policy, seeds, rivals_ratio)
    return np.array([d["match_rate"] for d in days])


# --- fact 3: constant ratios ------------------------------------------------------------------


def constant_ratio_sweep(
    seeds: Sequence[int] = range(10),
    ratios: Sequence[float] = RATIOS,
    profile: str | Profile = "beijing",
    rivals_ratio: float = RIVALS_RATIO,
) -> np.ndarray:
    """Daily revenue of the focal platform, shape (len(ratios), len(seeds)): row k holds the
    days of constant ratio ``ratios[k]``, all rows on the same seeds (common random numbers)."""
    prof = get_profile(profile)
    m = Market(prof)
    out = np.zeros((len(ratios), len(seeds)))
    for k, r in enumerate(ratios):
        for i, s in enumerate(seeds):
            out[k, i] = focal_day(prof, float(r), int(s), rivals_ratio, market=m)["revenue"]
    return out


# --- fact 4: a state-dependent rule -----------------------------------------------------------


def threshold_gain(
    seeds: Sequence[int] = range(10),
    profile: str | Profile = "beijing",
    rivals_ratio: float = RIVALS_RATIO,
    **params: Any,
) -> dict[str, Any]:
    """The ``threshold`` agent (default parameters unless given) against always-accept for
    the focal platform, on the same seeds.

    Returns:
        ``threshold`` and ``always_accept``: daily revenues per seed; ``paired``: the
        ``Paired`` comparison threshold - always-accept (``relative`` is the gain in mean daily
        revenue); ``threshold_days``: the threshold rule's day records.
    """
    prof = get_profile(profile)
    agent = make_threshold(prof, **params)
    thr_days = run_seeds(prof, agent, seeds, rivals_ratio)
    aa_days = run_seeds(prof, 1.0, seeds, rivals_ratio)
    thr = np.array([d["revenue"] for d in thr_days])
    aa = np.array([d["revenue"] for d in aa_days])
    return {
        "threshold": thr,
        "always_accept": aa,
        "paired": paired(thr, aa),
        "threshold_days": thr_days,
        "always_accept_days": aa_days,
    }


# --- fact 5: peaks and a thin fleet -----------------------------------------------------------


def hourly(series: np.ndarray, interval_minutes: int = 15) -> np.ndarray:
    """Sum a per-interval series (T, ...) into hours (24, ...)."""
    per_hour = 60 // interval_minutes
    series = np.asarray(series, dtype=np.float64)
    return series.reshape((-1, per_hour) + series.shape[1:]).sum(axis=1)


def hourly_shapes(profile: str | Profile = "beijing") -> dict[str, np.ndarray]:
    """The profile's mean orders per hour and type (24, 3) and mean online drivers per hour and
    platform (24, P) (the mean over the hour's intervals)."""
    prof = get_profile(profile)
    per_hour = 60 // prof.interval_minutes
    demand = hourly(prof.demand.sum(axis=1), prof.interval_minutes)
    supply = hourly(prof.supply.T, prof.interval_minutes) / per_hour
    return {"demand": demand, "supply": supply}


def peaks(profile: str | Profile = "beijing") -> dict[str, float]:
    """Where demand and supply peak (hours, from the profile's interval means).

    Returns ``morning_peak`` (hour of the demand maximum before noon), ``evening_peak`` (after
    noon), ``midday_trough`` (demand minimum between them, relative to the lower peak),
    ``supply_peak`` (hour of the supply maximum), ``supply_at_evening`` (supply at the evening
    demand peak relative to its maximum), ``supply_change_into_evening`` (supply at the evening
    peak relative to two hours before it), ``demand_per_driver_evening_vs_morning`` (orders per
    online driver at the evening peak over the same at the morning peak).
    """
    prof = get_profile(profile)
    T = prof.n_intervals
    per_hour = T / 24.0
    demand = prof.demand.sum(axis=(1, 2))
    supply = prof.supply.sum(axis=0)
    hours = (np.arange(T) + 0.5) / per_hour
    am = np.flatnonzero(hours < 12)
    pm = np.flatnonzero(hours >= 12)
    t_am = int(am[np.argmax(demand[am])])
    t_pm = int(pm[np.argmax(demand[pm])])
    trough = demand[t_am : t_pm + 1].min() / min(demand[t_am], demand[t_pm])
    t_before = max(0, t_pm - int(round(2 * per_hour)))
    return {
        "morning_peak": float(hours[t_am]),
        "evening_peak": float(hours[t_pm]),
        "midday_trough": float(trough),
        "night_to_peak": float(demand.min() / demand.max()),
        "supply_peak": float(hours[int(np.argmax(supply))]),
        "supply_at_evening": float(supply[t_pm] / supply.max()),
        "supply_change_into_evening": float(supply[t_pm] / supply[t_before]),
        "demand_per_driver_evening_vs_morning": float(
            (demand[t_pm] / supply[t_pm]) / (demand[t_am] / supply[t_am])
        ),
    }


def idle_histogram(
    profile: str | Profile = "beijing",
    seeds: Sequence[int] = range(10),
    hours: tuple[float, float] = (0.0, 24.0),
    rivals_ratio: float = RIVALS_RATIO,
) -> np.ndarray:
    """How many idle drivers each platform holds per cell at decision time, with the focal
    platform always accepting and the others at ``rivals_ratio``.

    Args:
        hours: the part of the day counted, [start, end) in hours (fact 6: 6:00 to 22:00).

    Returns:
        (P, K) counts: entry [p, k] is the number of cell-intervals (over the seeds' days and
        the hours' intervals) in which platform p held exactly k idle drivers.
    """
    prof = get_profile(profile)
    m = Market(prof)
    P, n = m.n_platforms, m.n_cells
    ratios = np.full((P, n), float(rivals_ratio))
    ratios[FOCAL] = 1.0
    per_hour = 60 / prof.interval_minutes
    first, last = int(round(hours[0] * per_hour)), int(round(hours[1] * per_hour))
    rows = []
    for s in seeds:
        m.reset(int(s))
        while not m.done:
            t = m.t
            iv = m.step(ratios)
            if first <= t < last:
                rows.append(iv.idle.sum(axis=2))  # (P, n)
    k = np.stack(rows, axis=1).reshape(P, -1)  # (P, cell-intervals)
    width = int(k.max()) + 1
    return np.stack([np.bincount(k[p], minlength=width) for p in range(P)])


@dataclass(frozen=True)
class Density:
    """How densely one platform's idle drivers cover the cells (from ``idle_histogram``).

    Attributes:
        held: share of cell-intervals where it holds any idle driver.
        median: median count among those (the lower median: the smallest k such that at least
            half of them hold k or fewer).
        one_of_held: among those, the share holding exactly one: there its ratio acts as a 0-1
            switch.
        zero_or_one: share of all cell-intervals holding 0 or 1.
        mean: mean idle drivers per cell-interval.
    """

    held: float
    median: int
    one_of_held: float
    zero_or_one: float
    mean: float


def density(histogram: np.ndarray) -> list[Density]:
    """Per platform, the ``Density`` of a (P, K) histogram of ``idle_histogram``."""
    out = []
    for h in np.asarray(histogram, dtype=np.int64):
        total, held = int(h.sum()), int(h[1:].sum())
        cum = np.cumsum(h[1:])
        out.append(
            Density(
                held=held / total,
                median=int(np.searchsorted(cum, held / 2.0) + 1) if held else 0,
                one_of_held=int(h[1]) / held if held else 0.0,
                zero_or_one=int(h[:2].sum()) / total,
                mean=float(np.dot(np.arange(h.size), h)) / total,
            )
        )
    return out


def sparse_fleet(
    profile: str | Profile = "beijing",
    seeds: Sequence[int] = range(10),
    platform: int | None = None,
    rivals_ratio: float = RIVALS_RATIO,
) -> dict[str, float]:
    """How thinly a platform's idle drivers cover the cells over the whole day, with the focal
    platform always accepting and the others at ``rivals_ratio``.

    Args:
        platform: index of the platform (default: the one with the smallest fleet).

    Returns:
        ``platform`` (index), ``zero_or_one`` (share of cell-intervals where the platform holds
        0 or 1 idle drivers at decision time), ``one_of_held`` (among cell-intervals where it
        holds any, the share with exactly one: there its ratio acts as a 0-1 switch),
        ``mean_idle_per_cell``.
    """
    prof = get_profile(profile)
    if platform is None:
        platform = int(np.argmin(prof.supply.sum(axis=1)))
    d = density(idle_histogram(prof, seeds, rivals_ratio=rivals_ratio))[platform]
    return {
        "platform": platform,
        "zero_or_one": d.zero_or_one,
        "one_of_held": d.one_of_held,
        "mean_idle_per_cell": d.mean,
    }


# --- fact 6: dense and sparse platforms -------------------------------------------------------

DENSE_HOURS = (6.0, 22.0)  # fact 6 counts the day from 6:00 to 22:00
DENSE_MIN_MEDIAN = 3  # platform 1: median idle drivers in a cell holding any
DENSE_MAX_ONE = 0.25  # platform 1: at most this share of such cells hold exactly one
SPARSE_MIN_ONE = 0.40  # platform 5: at least this share hold exactly one


def platform_density(
    profile: str | Profile = "beijing",
    seeds: Sequence[int] = range(10),
    hours: tuple[float, float] = DENSE_HOURS,
    rivals_ratio: float = RIVALS_RATIO,
) -> list[Density]:
    """Fact 6: per platform, how densely its idle drivers cover the cells from 6:00 to 22:00."""
    return density(idle_histogram(profile, seeds, hours, rivals_ratio))


# --- where: the model page's maps -------------------------------------------------------------


def per_cell_day(
    profile: Profile,
    seeds: Sequence[int],
    policy: float = 1.0,
    hours: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean per cell over seeds of orders, and of idle drivers of every platform (summed over
    the intervals in ``hours`` [start, end), or the whole day), with the focal platform at the
    constant ``policy``; each (n_cells,)."""
    m = Market(profile)
    n, P = m.n_cells, m.n_platforms
    ratios = np.full((P, n), RIVALS_RATIO)
    ratios[FOCAL] = policy
    per_hour = 60 // profile.interval_minutes
    orders = np.zeros(n)
    idle = np.zeros(n)
    for s in seeds:
        m.reset(int(s))
        while not m.done:
            t = m.t
            iv = m.step(ratios)
            if hours is None or hours[0] <= t // per_hour < hours[1]:
                orders += iv.orders.sum(axis=1)
                idle += iv.idle.sum(axis=(0, 2))
    return orders / len(seeds), idle / len(seeds)


def ring_type_mix(profile: Profile) -> np.ndarray:
    """(rings, 3) shares of order types 1, 2, 3 among each ring's expected orders of the day."""
    ring = profile.grid.ring
    per_cell = profile.demand.sum(axis=0)  # (n, 3)
    mix = np.array([per_cell[ring == k].sum(axis=0) for k in range(int(ring.max()) + 1)])
    return mix / mix.sum(axis=1, keepdims=True)


def threshold_by_ring(
    profile: Profile, threshold: dict[str, Any], hours: tuple[int, int]
) -> dict[int, float]:
    """The threshold rule's mean ratio per ring over the hours [start, end) of the days of
    ``threshold`` (a ``threshold_gain`` result)."""
    ratio_t = np.mean([d["ratio_t"] for d in threshold["threshold_days"]], axis=0)  # (T, n)
    per_hour = 60 // profile.interval_minutes
    hourly = ratio_t.reshape(24, per_hour, -1).mean(axis=1)  # (24, n)
    ring = profile.grid.ring
    part = hourly[hours[0] : hours[1]]
    return {k: float(part[:, ring == k].mean()) for k in range(int(ring.max()) + 1)}


def sparse_regime(profile: Profile, seeds: Sequence[int]) -> dict[str, Any]:
    """A sparse profile (``beijing_sparse``): density, match rate and the threshold rule with
    its defaults and with ``share=1``, on the same days."""
    default = threshold_gain(seeds, profile)
    share1 = threshold_gain(seeds, profile, share=1.0)
    return {
        "profile": profile,
        "seeds": seeds,
        "density": platform_density(profile, seeds),
        "match_rate": match_rate(profile, seeds),
        "default": default["paired"],
        "share1": share1["paired"],
        "share1_vs_default": paired(share1["threshold"], default["threshold"]),
    }
