"""Rule-based policies: constant ratios and a state-dependent threshold rule."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from agents.base import Agent, ObservationLayout, register


@register("fixed_ratio")
class FixedRatio(Agent):
    """The same discount ratio in every cell and interval (the paper's rivals use 0.3).

    Args:
        ratio: share of idle drivers with the discount option on, in [0, 1].
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        ratio: float = 0.3,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout)
        ratio = float(ratio)
        if not 0.0 <= ratio <= 1.0:
            raise ValueError(f"fixed_ratio: ratio must lie in [0, 1], got {ratio}")
        self.params = {"ratio": ratio}
        self._action = self._constant(ratio)

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        return self._action.copy()


@register("always_accept")
class AlwaysAccept(FixedRatio):
    """Every idle driver accepts Discount Express orders (ratio 1 everywhere)."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, ratio=1.0)
        self.params = {}


@register("threshold")
class Threshold(Agent):
    """Keep off the option only as many drivers as the cell's standard orders can absorb.

    In each cell the platform expects to win a ``share`` of the orders that pay the standard
    fare to an option-off driver (types 2 and 3, waiting at decision time). It keeps that many
    of its idle drivers off the option, so they serve those orders at the full fare, and turns
    the option on for the rest, who would otherwise wait idle while discount-only orders go to
    rivals. Where standard orders are scarce (the periphery, the night) the ratio tends to 1;
    where they are plentiful (the centre at peak hours) it falls towards ``floor``.

    Needs a grid observation with the channels ``idle_on``, ``idle_off``, ``orders_2`` and
    ``orders_3`` (``layout``).

    Args:
        share: expected share of a cell's type 2 and 3 orders won by this platform's
            option-off drivers (rivals compete for the same orders), >= 0.
        floor: lowest ratio the rule sets, in [0, 1].
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        share: float = 0.35,
        floor: float = 0.0,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout)
        if layout is None:
            raise ValueError("threshold: needs the grid layout of a MarketEnv observation")
        for name in ("idle_on", "idle_off", "orders_2", "orders_3"):
            layout.channel(name)
        share, floor = float(share), float(floor)
        if share < 0:
            raise ValueError(f"threshold: share must be >= 0, got {share}")
        if not 0.0 <= floor <= 1.0:
            raise ValueError(f"threshold: floor must lie in [0, 1], got {floor}")
        self.params = {"share": share, "floor": floor}

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        lay = self.layout
        assert lay is not None
        idle = lay.per_cell(obs, "idle_on") + lay.per_cell(obs, "idle_off")
        standard = lay.per_cell(obs, "orders_2") + lay.per_cell(obs, "orders_3")
        keep_off = np.minimum(idle, self.params["share"] * standard)
        ratio = np.where(idle > 0, 1.0 - keep_off / np.maximum(idle, 1e-9), 1.0)
        return self._constant(np.maximum(ratio, self.params["floor"]))
