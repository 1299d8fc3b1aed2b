"""A starter kit: a policy written as an ``agents.Agent`` subclass, entered by its file path.

How to write one (``docs/agents.md``, "In-process agents"):

1. Subclass ``agents.Agent`` and override ``act(obs, explore=False)``. ``obs`` is the
   platform's own observation, a float32 array (C, H, W) of channels on the grid's matrix;
   return one ratio per cell (the share of idle drivers who take Discount Express orders), a
   float32 array of ``self.action_space.shape``, inside [0, 1] (``self._constant`` clips and
   broadcasts).
2. Read the channels through ``self.layout`` (an ``agents.ObservationLayout``):
   ``self.layout.per_cell(obs, "idle_on")`` gives a channel's value at each cell in action
   order. The channels are those of ``marketsim.MarketEnv`` (``idle_on``, ``idle_off``,
   ``orders_1..3``, ``last_action``, ``matched_1..3``, ``time_sin``, ``time_cos``, ``mask``).
3. Declare the parameters as a ``Params`` model (an ``agents.AgentParams`` with a rule and a
   default per field): a scenario's ``params:`` are checked against it, so a misspelt name
   or a value out of range is an error naming the field before anything runs. The validated
   values are ``self.config`` (and ``self.params``, a dict).
4. A learner also overrides ``observe(obs, action, reward, next_obs, terminated, truncated)``,
   sets ``learns = True`` and saves what it learned (``checkpoint_state``/``restore_state``).
   A rule, as here, needs none of that.

Then name it in a scenario or a tournament, relative to the YAML file::

    platforms:
      platform_1: {agent: path/to/policy.py:CellRule, params: {keep_off: 0.5}}

and check that it loads with ``marketsim agents path/to/policy.py:CellRule``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from agents import Agent, AgentParams
from marketsim.schema import Number


class CellRuleParams(AgentParams):
    """``CellRule``'s parameters."""

    keep_off: Number(0) = Field(
        0.5, description="idle drivers kept option-off per waiting Standard-paying order"
    )
    floor: Number(0, 1) = Field(0.0, description="lowest ratio set where Discount orders wait")


class CellRule(Agent):
    """Per cell: the option on for the drivers that Standard-paying orders cannot keep busy,
    and off everywhere no Discount-only order waits.

    In each cell, from the platform's own observation:

    - no type 1 (Discount only) order waits: ratio 0. The option would only let option-on
      drivers take "either" orders at the discount fare, and no order needs it.
    - otherwise keep ``min(idle, keep_off * (orders_2 + orders_3))`` drivers option-off
      (they earn the full fare on the Standard-paying orders) and turn the option on for the
      rest: ``ratio = max(floor, 1 - kept / idle)``, 1 where the platform has no idle driver.
    """

    Params = CellRuleParams

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.layout is None:
            raise ValueError("CellRule needs a grid observation (a MarketEnv's layout)")

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        cells = self.layout.per_cell
        idle = cells(obs, "idle_on") + cells(obs, "idle_off")
        standard = cells(obs, "orders_2") + cells(obs, "orders_3")
        kept = np.minimum(idle, self.config.keep_off * standard)
        ratio = np.where(idle > 0, 1.0 - kept / np.maximum(idle, 1e-9), 1.0)
        ratio = np.maximum(ratio, self.config.floor)
        return self._constant(np.where(cells(obs, "orders_1") > 0, ratio, 0.0))
