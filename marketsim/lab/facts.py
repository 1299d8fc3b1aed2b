"""Measure the stylised facts of SPEC section 6 on a profile (default: the built-in ``beijing``).

Every measurement puts one *focal* platform (``platform_1``) against the others at a constant
discount ratio (0.3, the paper's rivals) and runs whole days with common random numbers: a
seed fixes the day's orders, drivers and tie-breaks, so two focal policies run with the same
seeds differ only through the policies. Comparisons are therefore paired per seed.

The functions are used by ``tests/test_facts.py`` and by ``tools/make_model_figures.py``
(which writes ``docs/model.md``):

- ``type_shares``: realised shares of the three order types (fact 1);
- ``focal_day``: one day's totals and per-interval series for a focal policy;
- ``match_rate``: the focal platform's idle-driver match rate when it always accepts (fact 2);
- ``constant_ratio_sweep``: daily revenue for constant ratios 0, 0.1, ..., 1 (fact 3);
- ``threshold_gain``: the ``threshold`` rule against always-accept, paired (fact 4);
- ``hourly_shapes`` and ``sparse_fleet``: peaks of demand and supply, and how thinly the
  smallest fleet covers the cells (fact 5);
- ``platform_density``: how many idle drivers each platform holds in a cell (fact 6).

Constant policies run on ``Market`` directly (no observation is built, about 7x faster);
``agents.Agent`` policies run through ``MarketEnv``, exactly as a user would run them. Both give
the same day for the same seed and policy (``tests/test_facts.py`` checks it).

Length (about 550 lines): one measurement per fact, with the paired-day machinery they share.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import agents
from marketsim.core.market import Market
from marketsim.core.profiles import Profile
from marketsim.core.profiles import get as get_profile
from marketsim.env import MarketEnv

FOCAL = 0  # platform_1
RIVALS_RATIO = 0.3  # the paper's rivals: 30% of their idle drivers accept Discount Express
RATIOS = tuple(round(0.1 * k, 1) for k in range(11))
DISCOUNT_TARGET = 0.837  # fact 1: share of orders requesting Discount Express (types 1 and 3)
MATCH_RATE_RANGE = (0.72, 0.85)  # fact 2
MIN_THRESHOLD_GAIN = 0.02  # fact 4

# A focal policy: a constant ratio, a per-cell array, a callable of the market, or an Agent.
Policy = Any


# --- statistics -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Paired:
    """A paired comparison over seeds: ``a - b`` per seed.

    Attributes:
        mean: mean difference.
        se: standard error of the mean difference.
        n: number of seeds.
        relative: mean difference over the mean of ``b`` (ratio of means minus 1).
        relative_se: standard error of ``relative`` (ratio estimator, delta method).
    """

    mean: float
    se: float
    n: int
    relative: float
    relative_se: float

    @property
    def t(self) -> float:
        return self.mean / self.se if self.se > 0 else float("inf") * np.sign(self.mean)

    def ci(self, z: float = 1.96) -> tuple[float, float]:
        """Normal-approximation confidence interval of the mean difference."""
        return self.mean - z * self.se, self.mean + z * self.se

    def relative_ci(self, z: float = 1.96) -> tuple[float, float]:
        return self.relative - z * self.relative_se, self.relative + z * self.relative_se


def paired(a: Sequence[float], b: Sequence[float]) -> Paired:
    """Compare per-seed values ``a`` and ``b`` (same seeds, same order)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError("paired: need two 1-D arrays of the same length >= 2")
    n = a.size
    d = a - b
    mb = b.mean()
    rel = a.mean() / mb - 1.0
    # Ratio estimator R = mean(a) / mean(b): var(R) ~ var(a - R b) / (n mean(b)^2).
    resid = a - (1.0 + rel) * b
    return Paired(
        mean=float(d.mean()),
        se=float(d.std(ddof=1) / np.sqrt(n)),
        n=n,
        relative=float(rel),
        relative_se=float(resid.std(ddof=1) / np.sqrt(n) / mb),
    )


def mean_ci(x: Sequence[float], z: float = 1.96) -> tuple[float, float]:
    """Mean and half-width of its normal-approximation confidence interval."""
    x = np.asarray(x, dtype=np.float64)
    return float(x.mean()), float(z * x.std(ddof=1) / np.sqrt(x.size))


# --- running days -----------------------------------------------------------------------------


def _profile(profile: str | Profile) -> Profile:
    return get_profile(profile)


def _is_agent(policy: Policy) -> bool:
    return hasattr(policy, "act") and hasattr(policy, "action_space")


def focal_day(
    profile: str | Profile,
    focal_policy: Policy,
    seed: int,
    rivals_ratio: float = RIVALS_RATIO,
    *,
    focal: int = FOCAL,
    market: Market | None = None,
) -> dict[str, Any]:
    """One day with the focal platform following ``focal_policy`` and the rest constant.

    Args:
        profile: a profile or built-in name.
        focal_policy: a ratio in [0, 1], an (n_cells,) array of ratios, a callable
            ``f(market) -> (n_cells,)`` evaluated at each decision time, or an ``agents.Agent``
            (run through ``MarketEnv`` on its own observation).
        seed: the episode seed (common random numbers).
        rivals_ratio: the constant ratio of every other platform.
        focal: index of the focal platform.
        market: a ``Market`` of ``profile`` to reuse (constant and callable policies only).

    Returns:
        Day totals for the focal platform: ``revenue``, ``revenue_standard``,
        ``revenue_discount``, ``matched`` (matched idle drivers), ``idle`` (idle drivers, summed
        over intervals), ``match_rate`` (their ratio); market-wide ``orders`` and ``served`` (3,)
        per type; and per-interval series ``revenue_t``, ``matched_t``, ``idle_t``,
        ``online_t`` ((T, P)), ``orders_t`` ((T, 3)), ``mean_ratio_t`` and ``ratio_t`` ((T, n), the
        focal platform's ratios).
    """
    if _is_agent(focal_policy):
        return _agent_day(_profile(profile), focal_policy, seed, rivals_ratio, focal)
    m = market if market is not None else Market(_profile(profile))
    m.reset(seed)
    P, n, T = m.n_platforms, m.n_cells, m.horizon
    ratios = np.full((P, n), float(rivals_ratio))
    constant = (
        None
        if callable(focal_policy)
        else np.broadcast_to(np.clip(np.asarray(focal_policy, dtype=np.float64), 0.0, 1.0), (n,))
    )
    rec = _Recorder(T, P)
    while not m.done:
        if constant is None:
            ratios[focal] = np.clip(focal_policy(m), 0.0, 1.0)
        else:
            ratios[focal] = constant
        iv = m.step(ratios)
        rec.add(iv, ratios[focal], focal)
    return rec.totals()


def _agent_day(
    profile: Profile, agent: Any, seed: int, rivals_ratio: float, focal: int
) -> dict[str, Any]:
    env = MarketEnv(profile)
    obs, _ = env.reset(seed=seed)
    names = env.possible_agents
    rival = np.full(env.grid.n_cells, rivals_ratio, dtype=np.float32)
    rec = _Recorder(env.horizon, len(names))
    agent.begin_episode()
    while env.agents:
        t = env.t
        action = agent.act(obs[names[focal]])
        actions = {a: rival for a in names}
        actions[names[focal]] = action
        obs, _, _, _, infos = env.step(actions)
        me, market = infos[names[focal]], infos[names[focal]]["market"]
        rec.put(
            t,
            revenue=me["revenue"],
            revenue_discount=me["revenue_discount"],
            matched=me["matched_1"] + me["matched_2"] + me["matched_3"],
            idle=me["idle_drivers"],
            online=[infos[a]["online_drivers"] for a in names],
            orders=[market[f"orders_{j}"] for j in (1, 2, 3)],
            served=[market[f"served_{j}"] for j in (1, 2, 3)],
            ratio=float(np.clip(np.asarray(action, dtype=np.float64), 0.0, 1.0).mean()),
        )
        rec.ratio_cells.append(np.clip(np.asarray(action, dtype=np.float64), 0.0, 1.0))
    agent.end_episode()
    return rec.totals()


class _Recorder:
    def __init__(self, T: int, P: int) -> None:
        self.revenue = np.zeros(T)
        self.revenue_discount = np.zeros(T)
        self.matched = np.zeros(T)
        self.idle = np.zeros(T)
        self.online = np.zeros((T, P))
        self.orders = np.zeros((T, 3))
        self.served = np.zeros((T, 3))
        self.ratio = np.zeros(T)
        self.ratio_cells: list[np.ndarray] = []

    def put(self, t: int, **values: Any) -> None:
        for name, value in values.items():
            getattr(self, name)[t] = value

    def add(self, iv: Any, ratio: np.ndarray, focal: int) -> None:
        self.put(
            iv.t,
            revenue=iv.revenue[focal],
            revenue_discount=iv.revenue_discount[focal],
            matched=iv.matched[focal].sum(),
            idle=iv.idle[focal].sum(),
            online=iv.online,
            orders=iv.orders.sum(axis=0),
            served=iv.served,
            ratio=float(np.mean(ratio)),
        )
        self.ratio_cells.append(np.array(ratio, dtype=np.float64))

    def totals(self) -> dict[str, Any]:
        idle = self.idle.sum()
        return {
            "revenue": float(self.revenue.sum()),
            "revenue_discount": float(self.revenue_discount.sum()),
            "revenue_standard": float(self.revenue.sum() - self.revenue_discount.sum()),
            "matched": float(self.matched.sum()),
            "idle": float(idle),
            "match_rate": float(self.matched.sum() / idle) if idle else 0.0,
            "orders": self.orders.sum(axis=0),
            "served": self.served.sum(axis=0),
            "revenue_t": self.revenue,
            "matched_t": self.matched,
            "idle_t": self.idle,
            "online_t": self.online,
            "orders_t": self.orders,
            "mean_ratio_t": self.ratio,
            "ratio_t": np.array(self.ratio_cells),
        }


def _run_seeds(
    profile: str | Profile, policy: Policy, seeds: Sequence[int], rivals_ratio: float
) -> list[dict[str, Any]]:
    prof = _profile(profile)
    market = None if _is_agent(policy) else Market(prof)
    return [focal_day(prof, policy, int(s), rivals_ratio, market=market) for s in seeds]


def make_threshold(profile: str | Profile = "beijing", seed: int | None = None, **params: Any):
    """The ``threshold`` agent for the focal platform of ``profile`` (default parameters
    unless given)."""
    env = MarketEnv(_profile(profile))
    layout = agents.ObservationLayout(
        channels=tuple(env.observation_channels), cell_ij=env.grid.ij, shape=env.grid.shape
    )
    name = env.possible_agents[FOCAL]
    return agents.make(
        "threshold",
        env.observation_space(name),
        env.action_space(name),
        seed=seed,
        layout=layout,
        **params,
    )


# --- fact 1: order types ----------------------------------------------------------------------


def type_shares(profile: str | Profile = "beijing", seeds: Sequence[int] = range(10)) -> np.ndarray:
    """Realised shares of order types 1, 2, 3 over the days of ``seeds`` (orders arrive
    independently of the policies, so no policy is needed)."""
    m = Market(_profile(profile))
    counts = np.zeros(3)
    for s in seeds:
        m.reset(int(s))
        counts += m.day.counts.sum(axis=(0, 1))
    return counts / counts.sum()


def expected_type_shares(profile: str | Profile = "beijing") -> np.ndarray:
    """The profile's mean shares of order types 1, 2, 3."""
    d = _profile(profile).demand.sum(axis=(0, 1))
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
    days = _run_seeds(profile, policy, seeds, rivals_ratio)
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
    prof = _profile(profile)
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
    prof = _profile(profile)
    agent = make_threshold(prof, **params)
    thr_days = _run_seeds(prof, agent, seeds, rivals_ratio)
    aa_days = _run_seeds(prof, 1.0, seeds, rivals_ratio)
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
    prof = _profile(profile)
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
    prof = _profile(profile)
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
    prof = _profile(profile)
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
    prof = _profile(profile)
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
