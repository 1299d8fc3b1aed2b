"""``SingleAgentMarketEnv``: one platform's view of a scenario as a Gymnasium env.

The other platforms follow their scenario policies (greedily: they act without exploration
and do not learn), so any single-agent RL library, Stable-Baselines3 for one, can train the
chosen platform against a fixed background.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from marketsim.env import MarketEnv
from marketsim.lab.lineup import build_agent
from marketsim.lab.scenario import Scenario, load_scenario, make_env
from marketsim.lab.seeding import agent_seed


class SingleAgentMarketEnv(gym.Env):
    """The market seen by ``platform``; the rest of the lineup comes from the scenario.

    Observation, action and reward are those of ``MarketEnv`` for ``platform`` (see its
    docstring); ``info`` is the platform's ``MarketEnv`` info. An episode is one day and ends
    with ``terminated=True``.

    Args:
        scenario: a ``Scenario`` or the path of a scenario file.
        platform: the platform this env controls.
        **env_overrides: ``MarketEnv`` keyword arguments replacing the scenario's
            (``horizon=8``, ``render_mode="ansi"``, ...).
    """

    metadata = MarketEnv.metadata

    def __init__(
        self,
        scenario: Scenario | str | Path,
        platform: str = "platform_1",
        **env_overrides: Any,
    ) -> None:
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.market_env = make_env(self.scenario, **env_overrides)
        if platform not in self.market_env.possible_agents:
            raise ValueError(
                f"unknown platform {platform!r}; platforms: "
                f"{', '.join(self.market_env.possible_agents)}"
            )
        self.platform = platform
        self.render_mode = self.market_env.render_mode
        self.observation_space = self.market_env.observation_space(platform)
        self.action_space = self.market_env.action_space(platform)
        self.background = {
            name: build_agent(self.market_env, name, cfg, agent_seed(self.scenario.seed, k))
            for k, (name, cfg) in enumerate(self.scenario.platforms.items())
            if name != platform
        }
        self._obs: dict[str, np.ndarray] = {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        # The market's seed comes from this env's np_random, so reset(seed=s) fixes the day
        # and later unseeded resets follow a reproducible sequence.
        market_seed = int(self.np_random.integers(2**31 - 1))
        self._obs, _ = self.market_env.reset(seed=market_seed, options=options)
        for agent in self.background.values():
            agent.begin_episode()
        return self._obs[self.platform], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.market_env.agents:
            raise RuntimeError("the episode is over; call reset()")
        actions = {name: agent.act(self._obs[name]) for name, agent in self.background.items()}
        actions[self.platform] = action
        obs, rewards, terms, truncs, infos = self.market_env.step(actions)
        self._obs = obs
        terminated = bool(terms[self.platform])
        if terminated:
            for agent in self.background.values():
                agent.end_episode()
        return (
            obs[self.platform],
            rewards[self.platform],
            terminated,
            bool(truncs[self.platform]),
            infos[self.platform],
        )

    def render(self) -> str | np.ndarray | None:
        return self.market_env.render()

    def close(self) -> None:
        self.market_env.close()
