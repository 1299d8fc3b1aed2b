"""``cell_bandit``: a per-cell contextual bandit, the yardstick the deep learners are held to.

Each interval, each cell is one pull of a bandit arm: the arm is a discount ratio from
``arms`` (default 0, 0.25, 0.5, 0.75, 1), the context is what the platform observes of the
cell (``CellFeatures``), and the payoff is the cell's own fares in that interval
(``reward_by_cell``, the env's ``revenue_by_cell``). The model is a ridge regression per arm
on the same features,

    fares_i(arm k) ~ phi(s_i) . (w + d_k)          (d_K = 0 for the top arm),

with a light penalty on the shared ``w`` (``ridge``) and a heavier one on the arms'
departures ``d_k`` from it (``arm_ridge``): arms seldom played borrow the shared fit, and
every feature interacts with the ratio, which is what a regression linear in the ratio
misses (``tools/percell_reference.py``'s old model earned half of this one's gain).

Learning is online and exact. ``observe`` adds each cell's row to its arm's sufficient
statistics (the Gram matrix X'X and X'y per arm, (K, F, F) and (K, F)); ``end_episode``
refits by one linear solve of size F K (about a millisecond, ``benchmarks/bench_bandit.py``). So a
checkpoint is those statistics, the weights and the generator: a resumed run equals the
uninterrupted one bit for bit, and no replay is kept.

Exploration per cell: uniformly random arms for the first ``warmup_days`` days (and until a
first refit), then epsilon-greedy (``epsilon``). Greedy (``explore=False``) plays the arm with
the highest predicted fares, ties to the higher ratio, so an agent that has seen nothing
plays always-accept.

Needs a grid observation with the market's channels (``layout``; ``agents.make(
"cell_bandit", env=env, platform=p)``) and ``reward_by_cell`` in ``observe`` (the lab passes
it to agents whose ``uses_reward_by_cell`` is true).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pydantic import Field

from agents import checkpoint
from agents.base import Agent, AgentParams, ObservationLayout, register
from marketsim.core.grid import HEX_KERNEL_MASK, hex_distance
from marketsim.schema import ConfigError, Integer, Number, Rule, check_number, rule_type

CHANNELS = ("idle_on", "idle_off", "orders_1", "orders_2", "orders_3")
CHANNELS += ("matched_1", "matched_2", "matched_3", "time_sin", "time_cos")


def _arms() -> Any:
    """At least two distinct ratios in [0, 1], returned sorted."""

    def check(value: Any) -> list[float]:
        if not isinstance(value, list | tuple) or len(value) < 2:
            raise ConfigError("", "must be a list of at least two ratios in [0, 1]")
        out = []
        for k, item in enumerate(value):
            try:
                out.append(check_number(item, 0.0, 1.0))
            except ConfigError as err:
                raise ConfigError(f"[{k}]", err.problem) from None
        if len(set(out)) != len(out):
            raise ConfigError("", f"must not repeat a ratio, got {out}")
        return sorted(out)

    return rule_type(Rule("list of numbers", "in [0, 1], two or more", check), list[float])


class CellBanditParams(AgentParams):
    """``cell_bandit``'s parameters."""

    arms: _arms() = Field(
        [0.0, 0.25, 0.5, 0.75, 1.0], description="the ratios a cell chooses from (sorted)"
    )
    warmup_days: Integer(0) = Field(
        5, description="days of uniformly random arms per cell before epsilon-greedy"
    )
    epsilon: Number(0, 1) = Field(
        0.1, description="after the warm-up, each cell's chance of a uniformly random arm"
    )
    ridge: Number(0) = Field(
        1e-4,
        description="penalty on the weights all arms share, relative to the mean of "
        "the Gram matrix's diagonal",
    )
    arm_ridge: Number(0) = Field(
        1e-2, description="penalty on each arm's departure from the shared weights (relative)"
    )


def ring_columns(cell_ij: np.ndarray) -> np.ndarray:
    """(n_cells, R) one-hot of each cell's ring 1..R around the grid's centre (the cell whose
    farthest cell is nearest); ring 0, the centre, is all zeros."""
    ij = np.asarray(cell_ij, dtype=np.int64)
    far = hex_distance(ij[:, None, 0] - ij[None, :, 0], ij[:, None, 1] - ij[None, :, 1])
    ring = far[int(np.argmin(far.max(axis=1)))]
    return (ring[:, None] == np.arange(1, int(ring.max()) + 1)[None, :]).astype(float)


class CellFeatures:
    """What the platform observes of each cell, as regression features: ``(n_cells, F)``.

    Columns: 1; its own idle drivers and their log1p; log1p of the cell's waiting orders of
    types 1-3, of its six neighbours' (summed), of its own matches per type in the last
    interval, of the neighbours' own idle drivers; orders of type 1, and of types 2 and 3,
    per own idle driver (what ``threshold`` reads); min(idle, type 2 + 3 orders) and
    min(idle, type 1 orders); sin and cos of the time of day and of twice it; one column per
    ring around the grid's centre (ring 0 is the constant's).
    """

    def __init__(self, layout: ObservationLayout) -> None:
        self.layout = layout
        self.index = [layout.channel(name) for name in CHANNELS]
        ij = np.asarray(layout.cell_ij, dtype=np.int64)
        n = len(ij)
        self.rows, self.cols = ij[:, 0], ij[:, 1]
        cell_at = np.full((layout.shape[0] + 2, layout.shape[1] + 2), n)  # n: no cell
        cell_at[ij[:, 0] + 1, ij[:, 1] + 1] = np.arange(n)
        offsets = [(i - 1, j - 1) for i, j in zip(*np.nonzero(HEX_KERNEL_MASK), strict=True)]
        offsets = [(di, dj) for di, dj in offsets if (di, dj) != (0, 0)]
        self.neighbours = np.stack(
            [cell_at[ij[:, 0] + 1 + di, ij[:, 1] + 1 + dj] for di, dj in offsets], axis=1
        )
        self.rings = ring_columns(ij)
        self.n_features = 21 + self.rings.shape[1]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        values = np.asarray(obs, dtype=np.float64)[self.index][:, self.rows, self.cols]
        idle = values[0] + values[1]
        orders, matched = values[2:5].T, values[5:8].T  # (n, 3)
        sin, cos = values[8], values[9]
        padded = np.vstack([orders, np.zeros((1, 3))])
        around = padded[self.neighbours].sum(axis=1)
        around_idle = np.append(idle, 0.0)[self.neighbours].sum(axis=1)
        per_driver = np.maximum(idle, 1.0)
        standard = orders[:, 1] + orders[:, 2]
        return np.column_stack(
            [
                np.ones_like(idle),
                np.log1p(idle),
                idle,
                np.log1p(orders),
                np.log1p(around),
                np.log1p(matched),
                np.log1p(around_idle),
                orders[:, 0] / per_driver,
                standard / per_driver,
                np.minimum(idle, standard),
                np.minimum(idle, orders[:, 0]),
                sin,
                cos,
                2.0 * sin * cos,
                cos * cos - sin * sin,
                self.rings,
            ]
        )


@register("cell_bandit")
class CellBandit(Agent):
    """A per-cell contextual bandit: a ridge regression per ratio on each cell's own fares.

    What it reads, how it explores and learns: the module docstring.

    Parameters: ``CellBanditParams`` (``arms``, ``warmup_days``, ``epsilon``, ``ridge``,
    ``arm_ridge``).
    """

    learns = True
    Params = CellBanditParams

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: Any,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        if layout is None:
            raise ValueError(
                "cell_bandit: needs the grid layout of a MarketEnv observation: "
                "agents.make('cell_bandit', env=env, platform=p)"
            )
        n = int(np.prod(action_space.shape))
        if len(layout.cell_ij) != n:
            raise ValueError(f"cell_bandit: {len(layout.cell_ij)} cells, {n} actions")
        self.features = CellFeatures(layout)
        self.arms = np.asarray(self.config.arms, dtype=np.float64)
        K, F = len(self.arms), self.features.n_features
        self.gram = np.zeros((K, F, F))
        self.moments = np.zeros((K, F))
        self.weights = np.zeros((F, K))
        self.fitted = False
        self.days = 0  # days begun
        self.rows = 0  # cell-intervals learned from
        self.rng = np.random.default_rng(np.random.SeedSequence(seed))
        self._explored = 0
        self._pulls = 0

    @property
    def uses_reward_by_cell(self) -> bool:
        return True

    def begin_episode(self) -> None:
        self.days += 1
        self._explored = self._pulls = 0

    def _warming_up(self) -> bool:
        return self.days <= self.config.warmup_days or not self.fitted

    def arm_values(self, obs: np.ndarray) -> np.ndarray:
        """Predicted fares of every arm in every cell: ``(n_cells, K)``."""
        return self.features(obs) @ self.weights

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        values = self.arm_values(obs)
        K = len(self.arms)
        arm = K - 1 - np.argmax(values[:, ::-1], axis=1)  # ties to the higher ratio
        if explore:
            n = len(arm)
            random = (
                np.ones(n, dtype=bool)
                if self._warming_up()
                else self.rng.random(n) < self.config.epsilon
            )
            arm = np.where(random, self.rng.integers(0, K, n), arm)
            self._explored += int(random.sum())
            self._pulls += n
        return self._constant(self.arms[arm])

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None = None,
    ) -> dict[str, float]:
        """Add each cell's (features, arm played, fares) to its arm's statistics."""
        if reward_by_cell is None:
            raise ValueError(
                "cell_bandit: observe needs reward_by_cell, each cell's own fares "
                "(the env's infos[platform]['revenue_by_cell'])"
            )
        X = self.features(obs)
        y = np.asarray(reward_by_cell, dtype=np.float64).reshape(-1)
        played = np.abs(np.asarray(action, dtype=np.float64).reshape(-1, 1) - self.arms).argmin(1)
        for k in np.unique(played):
            rows = played == k
            Xk = X[rows]
            self.gram[k] += Xk.T @ Xk
            self.moments[k] += Xk.T @ y[rows]
        self.rows += len(y)
        return {}

    def end_episode(self) -> dict[str, float]:
        """Refit on everything seen so far. Statistics: ``explored``, the day's share of
        random arms; ``rows``, the cell-intervals learned from so far."""
        self.refit()
        return {
            "explored": self._explored / self._pulls if self._pulls else 0.0,
            "rows": float(self.rows),
        }

    def refit(self) -> None:
        """Solve the ridge problem of the module docstring for ``weights``."""
        K, F = len(self.arms), self.features.n_features
        if self.rows == 0:
            return
        # Unknowns: the shared w (block K - 1) and d_k for arms 0..K-2 (blocks 0..K-2).
        G = np.zeros((K * F, K * F))
        b = np.zeros(K * F)
        top = slice((K - 1) * F, K * F)
        G[top, top] = self.gram.sum(axis=0)
        b[top] = self.moments.sum(axis=0)
        for k in range(K - 1):
            blk = slice(k * F, (k + 1) * F)
            G[blk, blk] = G[blk, top] = G[top, blk] = self.gram[k]
            b[blk] = self.moments[k]
        scale = float(np.mean(np.diag(G)))
        penalty = np.full(K * F, self.config.arm_ridge * scale)
        penalty[top] = self.config.ridge * scale
        G[np.diag_indices_from(G)] += penalty
        solution = np.linalg.solve(G, b).reshape(K, F)
        shared = solution[K - 1]
        self.weights = (shared[None, :] + np.vstack([solution[: K - 1], np.zeros(F)])).T
        self.fitted = True

    # --- checkpoints ------------------------------------------------------------------------

    def checkpoint_state(self) -> dict[str, Any]:
        return {
            "gram": self.gram,
            "moments": self.moments,
            "weights": self.weights,
            "fitted": self.fitted,
            "days": self.days,
            "rows": self.rows,
            "rng": self.rng.bit_generator.state,
        }

    def restore_state(self, saved: checkpoint.Saved) -> None:
        state = saved.state
        K, F = len(self.arms), self.features.n_features
        for name, shape in (("gram", (K, F, F)), ("moments", (K, F)), ("weights", (F, K))):
            value = np.asarray(state[name], dtype=np.float64)
            if value.shape != shape:
                raise checkpoint.CheckpointError(
                    f"{saved.path}: cell_bandit {name} of shape {value.shape}, expected {shape}"
                )
            setattr(self, name, value.copy())
        self.fitted = bool(state["fitted"])
        self.days = int(state["days"])
        self.rows = int(state["rows"])
        self.rng.bit_generator.state = state["rng"]
