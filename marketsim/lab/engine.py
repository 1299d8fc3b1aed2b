"""The one day loop: every day marketsim plays is ``play_day``.

The loop is the spec (CleanRL). Over a group of lineups (``Group``: one ``Lineup`` per seed,
their days in lockstep), per interval of the day:

- act: every live platform's agent chooses its action. On a learning day the learning
  platforms explore (``act(obs, explore=True)``); in a group of N > 1 lineups a learning
  platform's N learners act as one batched ``agents.population.Population``, in a group of one
  each learner acts on its own (a single run);
- step: each lineup's env steps with its actions, and the day's ``DayStats`` record the step;
- observe: on a learning day, each learning platform's learner gets its transition (Algorithm
  1: store it and run one update per interval), batched the same way.

A greedy day (``learn=False``) is the same loop with exploration and learning switched off:
the evaluation, a tournament's evaluation days, the always-accept reference day and the all-0.3
market day of a run all play it. Two hooks plug into the loop: ``after_act(actions)`` once every
agent has acted, before the step, with each lineup's actions (an agent's history is then that
of its action: ``marketsim.lab.refiner_gains``), and ``on_step(k, live, actions, rewards,
infos)`` after lineup k's step.

What happens around a day (episodes, the rows of ``metrics.csv``, reference days, the progress
bar, stop requests) is ``marketsim.lab.training``; run folders are ``marketsim.lab.runner``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import agents
from marketsim.lab.daystats import DayStats
from marketsim.lab.faults import close_agents
from marketsim.lab.lineup import build_agent
from marketsim.lab.scenario import Scenario, make_env
from marketsim.lab.seeding import agent_seed
from marketsim.schema import ConfigError, check_integer

# torch threads unless --threads says otherwise. One, not the core count: a training interval
# is small, so a second thread gains ~1.35x on an idle 2-core machine (pi-DDPG: 3.3 against
# 4.45 s per episode), but two threads run 2.5-7x slower than one when other processes hold
# the cores (OpenMP threads wait for each other); docs/training.md has the measurements.
DEFAULT_THREADS = 1

# on_step(k, live platforms, actions, rewards, infos): after lineup k's env.step.
StepHook = Callable[[int, list[str], dict[str, Any], dict[str, Any], dict[str, Any]], Any]
# after_act(actions): each lineup's actions, before the step.
ActHook = Callable[[list[dict[str, np.ndarray]]], Any]


def set_torch_threads(scenario: Scenario, threads: int | None = None) -> int | None:
    """Set torch's intra-op threads once for a run, if its lineup uses torch.

    Args:
        scenario: the run's scenario; nothing is imported or set for a rule-only lineup.
        threads: threads (>= 1); default ``DEFAULT_THREADS``.

    Returns:
        The threads set, or None if the lineup does not use torch.
    """
    for cfg in scenario.platforms.values():  # a kind's module imports torch if it uses it
        agents.agent_class(cfg.agent)
    uses_torch = "torch" in sys.modules
    if not uses_torch:
        return None
    try:
        threads = DEFAULT_THREADS if threads is None else check_integer(threads, minimum=1)
    except ConfigError as err:
        raise ConfigError("threads", err.problem) from None
    import torch  # only runs with learners set torch's threads

    torch.set_num_threads(threads)
    return threads


@dataclass
class Lineup:
    """One market in play: its env and one agent per platform.

    Attributes:
        env: the ``MarketEnv``.
        agents: each platform's agent, by platform.
        focal: the platform whose action ``DayStats`` traces per cell.
        learners: the platforms that explore and learn on a learning day.
    """

    env: Any
    agents: dict[str, Any]
    focal: str
    learners: tuple[str, ...] = ()

    def close(self) -> None:
        """Close every agent (``Agent.close``: an out-of-process agent's child process);
        safe twice. Whoever built the lineup closes it when its run, evaluation or match
        ends, however it ends."""
        close_agents(self.agents.values())


def build_lineup(scenario: Scenario) -> Lineup:
    """A scenario's env and agents, the k-th platform's seeded with ``agent_seed(seed, k)``."""
    env = make_env(scenario)
    players = {
        p: build_agent(env, p, scenario.platforms[p], agent_seed(scenario.seed, k))
        for k, p in enumerate(env.possible_agents)
    }
    return Lineup(env, players, scenario.focal, scenario.learners)


class Group:
    """Lineups whose days are played in lockstep (one per seed), and the populations their
    learners form: for N > 1 lineups, a learning platform whose learners are all DDPG-family
    acts and learns as one ``agents.population.Population``; otherwise each learner on its own.

    Args:
        lineups: at least one, all of one scenario but for the seed.
    """

    def __init__(self, lineups: Sequence[Lineup]) -> None:
        if not lineups:
            raise ValueError("a group needs at least one lineup")
        self.lineups = list(lineups)
        self.populations: dict[str, Any] = {}
        if len(self.lineups) > 1:
            for p in self.lineups[0].learners:
                population = _population([lineup.agents[p] for lineup in self.lineups])
                if population is not None:
                    self.populations[p] = population

    def sync(self) -> None:
        """Write every population's batched state back into its members (before a save)."""
        for population in self.populations.values():
            population.sync_members()


def _population(members: list[Any]) -> Any:
    """A population of ``members`` if they are learners of one batched kind, else None."""
    from agents.ddpg import DDPG  # torch: only groups of learners get here
    from agents.population import Population

    return Population(members) if all(isinstance(m, DDPG) for m in members) else None


@dataclass
class _Day:
    obs: dict[str, np.ndarray]
    stats: DayStats
    live: list[str]


def play_day(
    group: Group | Lineup,
    env_seeds: Sequence[int],
    *,
    learn: bool = False,
    after_act: ActHook | None = None,
    on_step: StepHook | None = None,
) -> list[DayStats]:
    """Play one day on every lineup of ``group``, lineup k's env reset with ``env_seeds[k]``.

    Args:
        group: the lineups (a ``Lineup`` alone is a group of one).
        env_seeds: one env seed per lineup.
        learn: a learning day (learners explore and observe); False: a greedy day.
        after_act: called at each interval once every agent has acted, before the step, with
            each lineup's actions (``ActHook``).
        on_step: called after each lineup's step (``StepHook``).

    Returns:
        Each lineup's ``DayStats`` (a learning day tracks the learners' actions). Agents'
        ``end_episode`` is the caller's (``training.Trainer``): a greedy day does not call it.
    """
    group = group if isinstance(group, Group) else Group([group])
    lineups = group.lineups
    if len(env_seeds) != len(lineups):
        raise ValueError(f"{len(env_seeds)} env seeds for {len(lineups)} lineups")
    days = [_begin(lineup, seed, learn) for lineup, seed in zip(lineups, env_seeds, strict=True)]
    while days[0].live:
        if any(day.live != days[0].live for day in days):
            raise RuntimeError("the lineups' days fell out of step")
        actions = _act(group, days, learn)
        if after_act is not None:
            after_act(actions)
        moves = [
            _step(k, lineup, day, chosen, learn, on_step)
            for k, (lineup, day, chosen) in enumerate(zip(lineups, days, actions, strict=True))
        ]
        if learn:
            _observe(group, days, moves)
    return [day.stats for day in days]


def _begin(lineup: Lineup, seed: int, learn: bool) -> _Day:
    env = lineup.env
    obs, _ = env.reset(seed=seed)
    for agent in lineup.agents.values():
        agent.begin_episode()
    stats = DayStats(
        list(env.possible_agents),
        int(env.horizon),
        env.grid.n_cells,
        lineup.focal,
        tracked=lineup.learners if learn else (),
    )
    return _Day(obs, stats, list(env.agents))


def _act(group: Group, days: list[_Day], learn: bool) -> list[dict[str, np.ndarray]]:
    """Every live platform's action in every lineup, platform by platform."""
    chosen: list[dict[str, np.ndarray]] = [{} for _ in days]
    for p in days[0].live:
        population = group.populations.get(p) if learn else None
        if population is not None:
            batch = population.act([day.obs[p] for day in days], explore=True)
            for mine, action in zip(chosen, batch, strict=True):
                mine[p] = action
            continue
        for lineup, day, mine in zip(group.lineups, days, chosen, strict=True):
            explore = learn and p in lineup.learners
            mine[p] = lineup.agents[p].act(day.obs[p], explore=explore)
    return chosen


def _step(
    k: int,
    lineup: Lineup,
    day: _Day,
    actions: dict[str, np.ndarray],
    learn: bool,
    on_step: StepHook | None,
) -> dict[str, dict[str, Any]]:
    """One ``env.step``, recorded; returns each learner's transition as the keyword arguments
    of its ``observe`` (none on a greedy day)."""
    next_obs, rewards, terms, truncs, infos = lineup.env.step(actions)
    moves = {}
    if learn:
        for p in day.live:
            if p not in lineup.learners:
                continue
            move = {
                "obs": day.obs[p],
                "action": actions[p],
                "reward": float(rewards[p]),
                "next_obs": next_obs.get(p, day.obs[p]),  # the env may drop finished agents' obs
                "terminated": bool(terms[p]),
                "truncated": bool(truncs[p]),
            }
            if lineup.agents[p].uses_reward_by_cell:
                move["reward_by_cell"] = infos[p]["revenue_by_cell"]
            moves[p] = move
    day.stats.add_step(actions, rewards, infos)
    if on_step is not None:
        on_step(k, day.live, actions, rewards, infos)
    day.obs = next_obs
    day.live = list(lineup.env.agents)
    return moves


def _observe(group: Group, days: list[_Day], moves: list[dict[str, dict[str, Any]]]) -> None:
    """Each learner's transition, one update per interval (Algorithm 1)."""
    for p in moves[0]:
        population = group.populations.get(p)
        if population is not None:
            stats = population.observe([move[p] for move in moves])
        else:
            stats = [
                lineup.agents[p].observe(**move[p])
                for lineup, move in zip(group.lineups, moves, strict=True)
            ]
        for day, mine in zip(days, stats, strict=True):
            day.stats.add_stats(p, mine)
