"""Paired market days: a focal platform against rivals at a constant ratio, on common seeds.

One *focal* platform (``platform_1``) plays a policy against the others at a constant discount
ratio (0.3, the paper's rivals) over whole days with common random numbers: a seed fixes the
day's orders, drivers and tie-breaks, so two focal policies run with the same seeds differ
only through the policies, and comparisons are paired per seed (``paired``, ``Paired``).
``marketsim.lab.facts`` measures the stylised facts with these days; ``tools/`` measure their
own policies with them (``focal_day``).

Constant policies run on ``Market`` directly (no observation is built, about 7x faster);
``agents.Agent`` policies run through ``MarketEnv``, exactly as a user would run them. Both give
the same day for the same seed and policy (``tests/test_facts.py`` checks it).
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


def is_agent(policy: Policy) -> bool:
    """Whether ``policy`` is an ``agents.Agent`` (played through ``MarketEnv``)."""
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
    if is_agent(focal_policy):
        return _agent_day(get_profile(profile), focal_policy, seed, rivals_ratio, focal)
    m = market if market is not None else Market(get_profile(profile))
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


def run_seeds(
    profile: str | Profile, policy: Policy, seeds: Sequence[int], rivals_ratio: float
) -> list[dict[str, Any]]:
    """``focal_day`` of ``policy`` on each seed (one ``Market`` reused for a constant)."""
    prof = get_profile(profile)
    market = None if is_agent(policy) else Market(prof)
    return [focal_day(prof, policy, int(s), rivals_ratio, market=market) for s in seeds]


def make_threshold(profile: str | Profile = "beijing", seed: int | None = None, **params: Any):
    """The ``threshold`` agent for the focal platform of ``profile`` (default parameters
    unless given)."""
    env = MarketEnv(get_profile(profile))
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
