"""``MarketEnv``: the market as a PettingZoo ``ParallelEnv`` of all platforms.

Agents
    ``platform_1`` ... ``platform_P`` (P = 5 for the built-in profile), all acting every
    interval.

Observation (per platform, its own view only; SPEC section 5)
    float32 array (C, H, W) on the grid's matrix (``env.grid``: 7 x 7 for the default 37
    cells; positions outside the grid are 0). Channels, in ``env.observation_channels`` order:

    ============ ==================================================================
    idle_on      own idle drivers with the discount option on, as left by the last action
    idle_off     own idle drivers with the option off
    orders_1..3  orders of type 1, 2, 3 waiting in the cell (the interval's arrivals are in)
    last_action  the platform's own action of the previous interval (0 at the first)
    matched_1..3 own drivers matched in the previous interval, per order type, by the cell
                 the driver was matched in
    time_sin     sin(2 pi t / T), t the interval about to be decided, T the day
    time_cos     cos(2 pi t / T)
    mask         1 where a cell sits
    ============ ==================================================================

Action
    ``Box(0, 1, (n_cells,), float32)``: per cell (in ``env.grid.cells`` order) the share of the
    platform's idle drivers who accept Discount Express orders. Values outside [0, 1] are
    clipped; NaN, inf or a wrong shape raise ``ValueError`` naming the platform.

Reward
    The fares of the orders the platform's drivers were matched to in the interval (Standard
    f(d) = 0.6 + 0.4 d, Discount 0.7 f(d), d the trip's grid distance).

Episode
    One day of ``horizon`` intervals (96 of 15 minutes). The last interval returns
    ``terminations`` True for every agent (a finite-horizon problem), and ``env.agents``
    becomes empty. There is no truncation. The observation returned with the termination has
    zero idle drivers and orders (the day is over), the last interval's action and matches,
    and the time channels of the last interval.

Info (``infos[platform]``)
    ``revenue``, ``revenue_standard``, ``revenue_discount``, ``matched_1..3``, ``idle_drivers``,
    ``match_rate`` (matched idle drivers / idle drivers), ``option_on`` (idle drivers with the
    option on), ``online_drivers``, ``interval``, ``revenue_by_cell`` (float64 array of
    n_cells: the fares of the platform's drivers matched in each cell, the cell the driver was
    in when matched, in action order; it sums to ``revenue`` up to rounding: the per-cell
    credit of the paper's per-grid matching results), and ``market``: ``orders_1..3``,
    ``served_1..3``, ``service_rate_1..3``, ``service_rate``, ``share`` (each platform's share of
    the interval's matches), ``gini`` (of online drivers' earnings today), ``earnings_on`` and
    ``earnings_off`` (mean earnings today of online drivers with the option on / off). The
    ``market`` dict is one object shared by all platforms' infos.

Version history
    v0: first release. Since 2026-12-16 the infos also hold ``revenue_by_cell`` (an addition;
    nothing else changed).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from marketsim.core.fares import Fares
from marketsim.core.grid import HexGrid
from marketsim.core.market import Interval, Market
from marketsim.core.profiles import Profile
from marketsim.core.profiles import get as get_profile

OBSERVATION_CHANNELS: tuple[str, ...] = (
    "idle_on",
    "idle_off",
    "orders_1",
    "orders_2",
    "orders_3",
    "last_action",
    "matched_1",
    "matched_2",
    "matched_3",
    "time_sin",
    "time_cos",
    "mask",
)
_CH = {name: k for k, name in enumerate(OBSERVATION_CHANNELS)}


class MarketEnv(ParallelEnv):
    """Five platforms (or the profile's count) choosing discount ratios per cell. See module doc.

    Args:
        profile: a ``Profile``, a built-in profile name or a profile ``.npz`` path.
        horizon: intervals per episode (default: the profile's day).
        matching: the integrator's rule ("priority").
        fares: fare schedule (default: the profile's).
        patience: intervals an unmatched order waits before it expires.
        render_mode: None, "ansi" or "rgb_array".
    """

    metadata = {"name": "marketsim_v0", "render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        profile: Profile | str = "beijing",
        *,
        horizon: int | None = None,
        matching: str = "priority",
        fares: Fares | None = None,
        patience: int = 1,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.profile = get_profile(profile)
        self.market = Market(self.profile, horizon, matching, fares, patience)
        self.grid: HexGrid = self.profile.grid
        self.horizon = self.market.horizon
        self.interval_minutes = self.profile.interval_minutes
        self.render_mode = render_mode
        self.observation_channels = OBSERVATION_CHANNELS
        self.possible_agents = list(self.profile.platforms)
        self.agents: list[str] = []
        n = self.grid.n_cells
        h, w = self.grid.shape
        low = np.zeros((len(OBSERVATION_CHANNELS), h, w), dtype=np.float32)
        high = np.full_like(low, np.inf)
        for name in ("time_sin", "time_cos"):
            low[_CH[name]] = -1.0
        for name in ("last_action", "time_sin", "time_cos", "mask"):
            high[_CH[name]] = 1.0
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self._act_space = spaces.Box(0.0, 1.0, shape=(n,), dtype=np.float32)
        self._hw = h * w
        self._flat = self.grid.ij[:, 0] * w + self.grid.ij[:, 1]  # cells in the flat matrix
        self._ones = np.ones(n, dtype=np.int64)
        # Observation values per cell, before they go onto the matrix; the mask channel is 1.
        self._values = np.ones((len(self.possible_agents), low.shape[0], n), dtype=np.float32)
        # The time channels (sin, cos) of every interval, as (2, 1) columns for ``_values``.
        n_intervals = self.profile.n_intervals
        phases = [2.0 * np.pi * t / n_intervals for t in range(n_intervals)]
        self._time_channels = np.array([[[np.sin(p)], [np.cos(p)]] for p in phases])
        self._last_action = np.zeros((len(self.possible_agents), n))
        self._last_matched = np.zeros((len(self.possible_agents), n, 3))
        self._last: Interval | None = None
        self._seed_count = 0
        self._base_seed: int | None = None

    # Spaces are built once and returned as the same objects (PettingZoo's convention).
    @functools.cache  # noqa: B019  (one env, a handful of agents)
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    @property
    def t(self) -> int:
        """The interval about to be decided."""
        return self.market.t

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start a day. ``seed`` fixes orders, drivers and tie-breaks; without a seed, days
        follow from the last seed given (or fresh entropy if none was)."""
        if seed is not None:
            self._base_seed = int(seed)
            self._seed_count = 0
            ss = np.random.SeedSequence(self._base_seed)
        elif self._base_seed is not None:
            self._seed_count += 1
            ss = np.random.SeedSequence([self._base_seed, self._seed_count])
        else:
            ss = np.random.SeedSequence()
        self.market.reset(ss)
        self.agents = list(self.possible_agents)
        self._last_action[:] = 0.0
        self._last_matched[:] = 0.0
        self._last = None
        obs = self._observations()
        infos: dict[str, dict[str, Any]] = {a: {} for a in self.agents}
        return obs, infos

    def step(
        self, actions: dict[str, np.ndarray]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        if not self.agents:
            raise RuntimeError("the episode is over; call reset()")
        ratios = self._ratios(actions)
        iv = self.market.step(ratios)
        self._last = iv
        self._last_action = ratios
        self._last_matched = iv.matched
        done = self.market.done
        infos = self._infos(iv)
        rewards = dict(zip(self.agents, iv.revenue.tolist(), strict=True))
        terms = {a: done for a in self.agents}
        truncs = {a: False for a in self.agents}
        obs = self._observations()
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def _ratios(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        n = self.grid.n_cells
        if len(actions) != len(self.possible_agents) or any(
            a not in actions for a in self.possible_agents
        ):
            missing = [a for a in self.possible_agents if a not in actions]
            if missing:
                raise ValueError(f"{missing[0]}: no action given")
            raise ValueError(
                f"actions for unknown agents: {sorted(set(actions) - set(self.possible_agents))}"
            )
        try:
            ratios = np.array([actions[a] for a in self.possible_agents], dtype=np.float64)
        except (ValueError, TypeError):
            ratios = None  # ragged or non-numeric: find the culprit below
        if ratios is None or ratios.shape != (len(self.possible_agents), n):
            ratios = np.empty((len(self.possible_agents), n))
            for k, agent in enumerate(self.possible_agents):
                try:
                    a = np.asarray(actions[agent], dtype=np.float64)
                except (ValueError, TypeError):
                    raise ValueError(f"{agent}: action is not numeric") from None
                if a.shape != (n,):
                    raise ValueError(f"{agent}: action must have shape ({n},), got {a.shape}")
                ratios[k] = a
        # A sum is finite when every term is (it may overflow for finite terms: then look).
        if not math.isfinite(np.add.reduce(ratios, axis=None)) and not np.isfinite(ratios).all():
            bad = self.possible_agents[int(np.flatnonzero(~np.isfinite(ratios).all(axis=1))[0])]
            raise ValueError(f"{bad}: action holds NaN or inf")
        ratios.clip(0.0, 1.0, out=ratios)  # np.clip's own path, without its wrapper
        return ratios

    def _observations(self) -> dict[str, np.ndarray]:
        m = self.market
        P = len(self.possible_agents)
        values = self._values  # scratch (P, C, n); every channel but the mask is set here
        if m.done:
            values[:, _CH["idle_on"] : _CH["orders_3"] + 1] = 0.0
            t = self.horizon - 1
        else:
            idle = m.idle_counts()  # (P, n, option off/on): reversed, the channels on, off
            values[:, _CH["idle_on"] : _CH["idle_off"] + 1] = idle[:, :, ::-1].transpose(0, 2, 1)
            values[:, _CH["orders_1"] : _CH["orders_3"] + 1] = m.waiting_orders().T
            t = m.t
        values[:, _CH["last_action"]] = self._last_action
        values[:, _CH["matched_1"] : _CH["matched_3"] + 1] = self._last_matched.transpose(0, 2, 1)
        values[:, _CH["time_sin"] : _CH["time_cos"] + 1] = self._time_channels[t]
        obs = np.zeros((P, len(OBSERVATION_CHANNELS), self._hw), dtype=np.float32)
        obs[:, :, self._flat] = values
        obs = obs.reshape((P,) + self._obs_space.shape)
        return {a: obs[k] for k, a in enumerate(self.possible_agents)}

    def _infos(self, iv: Interval) -> dict[str, dict[str, Any]]:
        m = self.market
        # Sums over the cells as products with a vector of ones: for these small integer
        # arrays that is a few times faster than .sum over the middle axis, and exact.
        ones = self._ones
        per_type = (ones @ iv.matched).tolist()  # (P, 3)
        idle_by_option = (ones @ iv.idle).tolist()  # (P, 2): off, on
        o1, o2, o3 = (ones @ iv.orders).tolist()
        s1, s2, s3 = iv.served.tolist()
        matched_all = [a + b + c for a, b, c in per_type]
        total_matched = sum(matched_all)
        earnings_on, earnings_off = m.earnings_by_option()
        if total_matched:
            share = [float(x) / float(total_matched) for x in matched_all]
        else:
            share = [0.0] * len(matched_all)
        market: dict[str, Any] = {
            "orders_1": o1,
            "orders_2": o2,
            "orders_3": o3,
            "served_1": s1,
            "served_2": s2,
            "served_3": s3,
            "service_rate_1": _ratio(s1, o1),
            "service_rate_2": _ratio(s2, o2),
            "service_rate_3": _ratio(s3, o3),
            "service_rate": _ratio(s1 + s2 + s3, o1 + o2 + o3),
            "share": dict(zip(self.possible_agents, share, strict=True)),
            "gini": m.earnings_gini(),
            "earnings_on": earnings_on,
            "earnings_off": earnings_off,
        }
        t = iv.t
        infos = {}
        for a, revenue, discount, (m1, m2, m3), matched, (off, on), online, by_cell in zip(
            self.possible_agents,
            iv.revenue.tolist(),
            iv.revenue_discount.tolist(),
            per_type,
            matched_all,
            idle_by_option,
            iv.online.tolist(),
            iv.revenue_by_cell,
            strict=True,
        ):
            idle = off + on
            infos[a] = {
                "revenue": revenue,
                "revenue_standard": revenue - discount,
                "revenue_discount": discount,
                "matched_1": m1,
                "matched_2": m2,
                "matched_3": m3,
                "idle_drivers": idle,
                "match_rate": float(matched) / float(idle) if idle else 0.0,
                "option_on": on,
                "online_drivers": online,
                "interval": t,
                "revenue_by_cell": by_cell,
                "market": market,
            }
        return infos

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            return None
        if self.render_mode == "ansi":
            return self._render_ansi()
        from marketsim.plots import render_rgb  # matplotlib: only to draw a frame

        values = self._last_action[0] if self._last is not None else np.zeros(self.grid.n_cells)
        return render_rgb(self.grid, values)

    def _render_ansi(self) -> str:
        m = self.market
        hour = m.t * self.interval_minutes / 60.0
        lines = [f"marketsim  interval {m.t}/{self.horizon}  ({hour:05.2f} h)"]
        if self._last is None:
            lines.append("  no interval run yet")
            return "\n".join(lines)
        iv = self._last
        orders = iv.orders.sum(axis=0)
        lines.append(
            f"  orders waiting (type 1/2/3): {orders[0]}/{orders[1]}/{orders[2]}"
            f"  served: {iv.served.sum()} ({_ratio(iv.served.sum(), orders.sum()):.0%})"
        )
        for k, a in enumerate(self.possible_agents):
            idle = int(iv.idle[k].sum())
            matched = int(iv.matched[k].sum())
            lines.append(
                f"  {a:<11} idle {idle:4d}  option on {int(iv.idle[k, :, 1].sum()):4d}"
                f"  matched {matched:4d}  revenue {iv.revenue[k]:8.2f}"
                f"  mean ratio {self._last_action[k].mean():.2f}"
            )
        return "\n".join(lines)

    def close(self) -> None:
        pass


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den else 0.0
