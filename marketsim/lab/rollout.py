"""Playing days: the greedy day an evaluation or a tournament plays, and torch's threads.

Shared by the runner, the evaluation and the tournaments, so none of them imports another
for these.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import agents
from marketsim.lab.rundir import DayLog
from marketsim.lab.scenario import Scenario

# torch threads unless --threads says otherwise. One, not the core count: a training interval
# is small, so a second thread gains ~1.35x on an idle 2-core machine (pi-DDPG: 3.3 against
# 4.45 s per episode), but two threads run 2.5-7x slower than one when other processes hold
# the cores (OpenMP threads wait for each other); docs/training.md has the measurements.
DEFAULT_THREADS = 1


def set_torch_threads(scenario: Scenario, threads: int | None = None) -> int | None:
    """Set torch's intra-op threads once for a run, if its lineup uses torch.

    Args:
        scenario: the run's scenario; nothing is imported or set for a rule-only lineup.
        threads: threads (>= 1); default ``DEFAULT_THREADS``.

    Returns:
        The threads set, or None if the lineup does not use torch.
    """
    uses_torch = "torch" in sys.modules or any(
        agents.agent_class(cfg.agent).learns for cfg in scenario.platforms.values()
    )
    if not uses_torch:
        return None
    if threads is None:
        threads = DEFAULT_THREADS
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    import torch  # only runs with learners set torch's threads

    torch.set_num_threads(threads)
    return threads


def play_greedy_day(
    env: Any,
    players: dict[str, Any],
    env_seed: int,
    focal: str,
    after_act: Callable[[], Any] | None = None,
) -> list[dict[str, Any]]:
    """One day with every agent greedy (no exploration, no learning). ``after_act``, if
    given, is called at each interval once every agent has acted, before the step (an agent's
    current history is then that of its action: ``marketsim.lab.refiner_gains``).

    Returns:
        Per platform, in the env's order, the day's figures (``DayLog.day_rows``).
    """
    obs, _ = env.reset(seed=env_seed)
    for agent in players.values():
        agent.begin_episode()
    log = DayLog(list(env.possible_agents), int(env.horizon), env.grid.n_cells, focal)
    while env.agents:
        live = list(env.agents)
        actions = {p: players[p].act(obs[p], explore=False) for p in live}
        if after_act is not None:
            after_act()
        obs, rewards, _, _, infos = env.step(actions)
        log.add_step(actions, rewards, infos)
    return log.day_rows()
