"""``order_mix``: a marketsim agent kind from an installed package, written as a plain class.

The class does not import marketsim: it has ``act(obs)`` (and may have ``begin_episode()``,
``observe(obs, action, reward, next_obs, terminated, truncated)`` and ``end_episode()``), and
marketsim's adapter (``agents.user.PlainAgent``) makes it an agent. Its constructor takes the
``params:`` of the YAML as keywords, plus whichever of ``observation_space``,
``action_space``, ``seed`` and ``layout`` it names. ``pyproject.toml`` registers it under the
entry-point group ``marketsim.agents``::

    [project.entry-points."marketsim.agents"]
    order_mix = "order_mix:OrderMix"

so after ``pip install .`` a scenario names it ``agent: order_mix`` and ``marketsim agents``
lists it with this distribution's name and version.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class OrderMix:
    """The option on, in each cell, for the share of waiting orders that only an option-on
    driver can serve (type 1, Discount only); for every idle driver where they outnumber
    the waiting orders (``surplus_ratio``).

    Args:
        action_space: the platform's action space (a Box of one ratio per cell).
        layout: the grid layout (``layout.per_cell(obs, channel)``), given by the host.
        surplus_ratio: the ratio where idle drivers outnumber the waiting orders, in [0, 1].
    """

    def __init__(self, action_space: Any, layout: Any, surplus_ratio: float = 1.0) -> None:
        if not 0.0 <= surplus_ratio <= 1.0:
            raise ValueError(f"surplus_ratio must lie in [0, 1], got {surplus_ratio}")
        if layout is None:
            raise ValueError("order_mix needs a grid observation (a MarketEnv's layout)")
        self.shape = action_space.shape
        self.layout = layout
        self.surplus_ratio = surplus_ratio

    def act(self, obs: np.ndarray) -> np.ndarray:
        cells = self.layout.per_cell
        idle = cells(obs, "idle_on") + cells(obs, "idle_off")
        discount = cells(obs, "orders_1")
        waiting = discount + cells(obs, "orders_2") + cells(obs, "orders_3")
        mix = np.where(waiting > 0, discount / np.maximum(waiting, 1e-9), 1.0)
        ratio = np.where(idle > waiting, self.surplus_ratio, mix)
        return ratio.astype(np.float32).reshape(self.shape)
