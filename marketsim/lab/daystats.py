"""A day's statistics in memory: what the platforms and the market did, interval by interval,
and the day's figures made from them (``DayStats.day_rows``).

Every day played (``marketsim.lab.engine.play_day``: training, reference and greedy days alike)
fills one ``DayStats`` per lineup; a run folder's ``metrics.csv`` and ``traces.npz``
(``marketsim.lab.rundir``), ``evaluation.csv`` and a tournament's results are made from them.
No file is written here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

# Per-platform infos summed over the day.
SUMMED = (
    "revenue",
    "revenue_standard",
    "revenue_discount",
    "matched_1",
    "matched_2",
    "matched_3",
    "idle_drivers",
)
# Per-platform infos averaged over the intervals (they are levels, not flows).
AVERAGED = ("option_on", "online_drivers")
ORDER_TYPES = (1, 2, 3)
# A platform's figures for one day (``DayStats.day_rows``): metrics.csv's and evaluation.csv's
# (and, prefixed, a tournament's results.csv).
DAY_COLUMNS = (
    *SUMMED,
    *AVERAGED,
    "match_rate",
    "share",
    *(f"orders_{j}" for j in ORDER_TYPES),
    *(f"served_{j}" for j in ORDER_TYPES),
    "service_rate",
    "gini",
)


class DayStats:
    """The per-interval figures of one episode, and the day totals made from them.

    Args:
        platforms: platform names, in the env's order.
        horizon: intervals in the day.
        n_cells: cells of the grid.
        focal: the platform whose action is traced per cell.
        tracked: platforms whose actions are kept per interval and cell (``actions``).
    """

    def __init__(
        self,
        platforms: list[str],
        horizon: int,
        n_cells: int,
        focal: str,
        tracked: Iterable[str] = (),
    ) -> None:
        self.platforms = platforms
        self.horizon = horizon
        self.focal = focal
        m = len(platforms)
        self.per_platform = {k: np.zeros((horizon, m)) for k in (*SUMMED, *AVERAGED, "reward")}
        self.orders = np.zeros((horizon, 3))
        self.served = np.zeros((horizon, 3))
        self.focal_action = np.zeros((horizon, n_cells), dtype=np.float32)
        self.actions = {p: np.zeros((horizon, n_cells), dtype=np.float32) for p in tracked}
        self.gini = math.nan
        self.steps = 0
        self.stats: dict[str, dict[str, list[float]]] = {p: {} for p in platforms}

    def add_step(
        self,
        actions: Mapping[str, np.ndarray],
        rewards: Mapping[str, float],
        infos: Mapping[str, Mapping[str, Any]],
    ) -> None:
        """Record one ``env.step``: its actions, rewards and infos."""
        t = self.steps
        if t >= self.horizon:
            raise RuntimeError(f"env ran past its horizon of {self.horizon} intervals")
        for k, p in enumerate(self.platforms):
            info = infos.get(p)
            if info is None:
                continue
            for key in (*SUMMED, *AVERAGED):
                self.per_platform[key][t, k] = float(info[key])
            self.per_platform["reward"][t, k] = float(rewards.get(p, 0.0))
        market = next(iter(infos.values()))["market"]  # one market dict shared by all infos
        self.orders[t] = [float(market[f"orders_{j}"]) for j in ORDER_TYPES]
        self.served[t] = [float(market[f"served_{j}"]) for j in ORDER_TYPES]
        self.gini = float(market["gini"])  # of the day's earnings so far: the last is the day's
        if self.focal in actions:
            action = np.asarray(actions[self.focal], dtype=np.float32)
            self.focal_action[t] = np.clip(action, 0.0, 1.0)
        for p, log in self.actions.items():
            if p in actions:
                log[t] = np.clip(np.asarray(actions[p], dtype=np.float32), 0.0, 1.0)
        self.steps += 1

    def add_stats(self, platform: str, stats: Mapping[str, float] | None) -> None:
        """Record the statistics a learner's ``observe`` returned."""
        for key, value in (stats or {}).items():
            self.stats[platform].setdefault(key, []).append(float(value))

    def mean_stats(self, platform: str) -> dict[str, float]:
        """Each ``observe`` statistic of ``platform``, averaged over the day."""
        return {key: float(np.mean(v)) for key, v in self.stats[platform].items() if v}

    def matched(self) -> np.ndarray:
        """(T, M) matches per interval and platform, all order types."""
        return sum(self.per_platform[f"matched_{j}"] for j in ORDER_TYPES)

    def day_rows(self) -> list[dict[str, Any]]:
        """Per platform, the day's figures of ``metrics.csv`` from ``reward`` to ``gini``."""
        steps = self.steps
        matched = self.matched()[:steps]
        all_matched = float(matched.sum())
        day_orders = self.orders[:steps].sum(axis=0)
        day_served = self.served[:steps].sum(axis=0)
        total_orders = float(day_orders.sum())
        rows = []
        for k in range(len(self.platforms)):
            row: dict[str, Any] = {"reward": float(self.per_platform["reward"][:steps, k].sum())}
            for key in SUMMED:
                total = float(self.per_platform[key][:steps, k].sum())
                row[key] = total if key.startswith("revenue") else int(round(total))
            for key in AVERAGED:
                column = self.per_platform[key][:steps, k]
                row[key] = float(column.mean()) if steps else math.nan
            own = float(matched[:, k].sum())
            idle = row["idle_drivers"]
            row["match_rate"] = own / idle if idle > 0 else math.nan  # the day's, not a mean
            row["share"] = own / all_matched if all_matched > 0 else math.nan
            for j in ORDER_TYPES:
                row[f"orders_{j}"] = int(day_orders[j - 1])
            for j in ORDER_TYPES:
                row[f"served_{j}"] = int(day_served[j - 1])
            served = float(day_served.sum())
            row["service_rate"] = served / total_orders if total_orders > 0 else math.nan
            row["gini"] = self.gini
            rows.append(row)
        return rows

    def traces(self) -> dict[str, np.ndarray]:
        """The per-interval arrays ``TraceAccumulator.add`` takes."""
        return {
            "online_drivers": self.per_platform["online_drivers"],
            "idle_drivers": self.per_platform["idle_drivers"],
            "matched": self.matched(),
            "option_on": self.per_platform["option_on"],
            "revenue": self.per_platform["revenue"],
            "orders": self.orders,
            "served": self.served,
            "focal_action": self.focal_action,
        }
