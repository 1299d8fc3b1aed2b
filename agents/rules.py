"""Rule-based policies: constant ratios and a state-dependent threshold rule."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pydantic import Field

from agents.base import Agent, AgentParams, ObservationLayout, register
from marketsim.schema import Number


class FixedRatioParams(AgentParams):
    """``fixed_ratio``'s parameters."""

    ratio: Number(0, 1) = Field(
        0.3, description="share of idle drivers with the discount option on, everywhere, always"
    )


class ThresholdParams(AgentParams):
    """``threshold``'s parameters (the rule: ``Threshold``)."""

    share: Number(0) = Field(
        0.5,
        description="drivers kept option-off per waiting type 2 or 3 order in the cell (0 gives "
        "always-accept); near the best on `beijing`, where 1.0 loses to always-accept; 1.0 is "
        "better on `beijing_sparse` (`tools/tune_threshold.py`)",
    )
    floor: Number(0, 1) = Field(0.0, description="lowest ratio the rule sets")


@register("fixed_ratio")
class FixedRatio(Agent):
    """The same discount ratio in every cell and interval (the paper's rivals use 0.3).

    Parameters: ``FixedRatioParams`` (``ratio``, in [0, 1]).
    """

    Params = FixedRatioParams

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: float,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        self._action = self._constant(self._ratio())

    def _ratio(self) -> float:
        return self.config.ratio

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        return self._action.copy()


@register("always_accept")
class AlwaysAccept(FixedRatio):
    """Every idle driver accepts Discount Express orders (ratio 1 everywhere)."""

    Params = AgentParams  # no parameters

    def _ratio(self) -> float:
        return 1.0


@register("threshold")
class Threshold(Agent):
    """Keep off the option only as many drivers as the cell's standard-paying orders.

    The rule, per cell and interval, from the platform's own observation only:

        keep_off = min(idle, share * (orders_2 + orders_3))
        ratio    = max(floor, 1 - keep_off / idle)        (1 where the cell has no idle driver)

    where ``idle`` is the platform's idle drivers in the cell and ``orders_2 + orders_3`` the
    waiting orders that pay an option-off driver the Standard fare (type 2 "Standard only" and
    type 3 "either"; the integrator offers both to option-off drivers first). Why: an option-on
    driver is the only one who can take the dominant type 1 (Discount only) orders, but at 70%
    of the fare; an option-off driver earns the full fare, but only where standard-paying orders
    are left for it. So the platform keeps drivers off where such orders are plentiful (central
    cells at the peaks, where drivers are short and every driver gets an order anyway) and turns
    the option on everywhere else (the periphery and the night, where idle drivers wait and only
    type 1 orders would reach them). On the built-in ``beijing`` profile, against four platforms
    at 0.3, the defaults earn about 4.3% more than always accepting (``docs/model.md``, fact 4;
    ``tools/tune_threshold.py`` tunes ``share`` and ``floor`` on training days and reports the
    tuned rule on held-out days). On the sparse ``beijing_sparse`` profile, where a cell holds
    one driver or none, ``share=1`` does better.

    Needs a grid observation with the channels ``idle_on``, ``idle_off``, ``orders_2`` and
    ``orders_3`` (``layout``).

    Parameters (``ThresholdParams``):
        share: drivers kept off per waiting type 2 or 3 order in the cell, >= 0 (rivals' option-
            off drivers compete for the same orders, so less than one; 0 gives always-accept).
        floor: lowest ratio the rule sets, in [0, 1].
    """

    Params = ThresholdParams

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: float,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        if layout is None:
            raise ValueError("threshold: needs the grid layout of a MarketEnv observation")
        for name in ("idle_on", "idle_off", "orders_2", "orders_3"):
            layout.channel(name)

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        lay = self.layout
        assert lay is not None
        idle = lay.per_cell(obs, "idle_on") + lay.per_cell(obs, "idle_off")
        standard = lay.per_cell(obs, "orders_2") + lay.per_cell(obs, "orders_3")
        keep_off = np.minimum(idle, self.params["share"] * standard)
        ratio = np.where(idle > 0, 1.0 - keep_off / np.maximum(idle, 1e-9), 1.0)
        return self._constant(np.maximum(ratio, self.params["floor"]))
