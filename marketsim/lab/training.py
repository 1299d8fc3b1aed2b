"""Training episodes: the learning day of every lineup, its reference days and its rows, and
the loop over episodes that observers watch.

``Trainer(group, scenarios).play_episode(e)`` plays episode e (0-based) on every lineup of the
group in lockstep (``engine.play_day`` with ``learn=True``, lineup k's env reset with
``episode_seed(seed_k, e)``), then ends each lineup's day: its reference days
(``References``), then every agent's ``end_episode``; the result is one ``EpisodeResult`` per
lineup, whose rows are ``metrics.csv``'s.

``train(trainer, episodes, observers, stop)`` is a run's loop over episodes. What watches it
plugs in as an ``Observer``: a run folder's writers and checkpoints (``marketsim.lab.runner``),
the progress bar (``Progress``); ``stop`` (``signals.StopRequests``) ends the loop after the
episode in flight. A tournament's match trains with a ``Trainer`` and no observer: in memory.

Seeds (``marketsim.lab.scenario.episode_seed``): episode e shows the same order arrivals to
every scenario with the same root seed, whatever its policies (common random numbers).
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import agents
from marketsim.lab.engine import Group, Lineup, play_day
from marketsim.lab.faults import (
    FAULTS_COLUMN,
    REFERENCE,
    TRAIN,
    any_out_of_process,
    bind_agents,
    count_by_platform,
    take_faults,
)
from marketsim.lab.lineup import agent_layout, build_agent
from marketsim.lab.rundir import (
    ALL_FIXED_COLUMNS,
    ALL_FIXED_RATIO,
    REFERENCE_COLUMN,
    RUNNER_COLUMNS,
)
from marketsim.lab.scenario import Scenario, make_env
from marketsim.lab.seeding import agent_seed, episode_seed
from marketsim.lab.signals import StopRequests

REFERENCE_AGENT = "always_accept"


@dataclasses.dataclass
class EpisodeResult:
    """What one episode produced on one lineup.

    Attributes:
        episode: 0-based episode index.
        env_seed: the seed the env was reset with.
        rows: one ``metrics.csv`` row per platform, in platform order.
        traces: per-interval arrays of this episode (see ``rundir.TraceAccumulator``).
        actions: (T, N) actions of each learning platform (see ``rundir.ActionLog``).
        faults: the faults of the day and of its reference days, as ``faults.FAULT_COLUMNS``
            rows (phase ``train`` or ``reference``); empty for in-process agents.
    """

    episode: int
    env_seed: int
    rows: list[dict[str, Any]]
    traces: dict[str, np.ndarray]
    actions: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    faults: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def revenue(self, platform: str) -> float:
        """The platform's revenue of the day."""
        return next(r["revenue"] for r in self.rows if r["platform"] == platform)


class References:
    """The reference days a learning run's rows carry, each a greedy day on the episode's seed:

    - the always-accept day (every learning platform on ``always_accept``, the others as
      configured): ``REFERENCE_COLUMN`` of each learner, the level its learning curve is
      compared with (~0.1 s a day where the scenario is rule-based);
    - with two or more learners, the all-0.3 market (every platform ``fixed_ratio`` 0.3, the
      paper's rivals' policy, nobody learning): ``ALL_FIXED_COLUMNS`` of every platform, what
      the several-learners report section compares with (``reports.learners``).

    Each has its own env and agents, so it neither draws from nor changes the state of the
    lineup that trains; an out-of-process platform among them is a process of its own, with
    its own log (``bind``) and faults (phase ``reference``).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        learners = scenario.learners
        self.always_accept = _always_accept_lineup(scenario) if learners else None
        self.all_fixed = _all_fixed_lineup(scenario) if len(learners) >= 2 else None

    def day(self, env_seed: int) -> dict[str, dict[str, Any]]:
        """Per platform, the reference columns of the day with env seed ``env_seed``."""
        out: dict[str, dict[str, Any]] = {p: {} for p in self.scenario.platforms}
        if self.always_accept is not None:
            revenue = always_accept_revenue(self.always_accept, env_seed)
            for p in self.scenario.learners:
                out[p][REFERENCE_COLUMN] = revenue[p]
        if self.all_fixed is not None:
            (stats,) = play_day(self.all_fixed, [env_seed])
            rows = stats.day_rows()
            revenue_column, service_column = ALL_FIXED_COLUMNS
            for p, row in zip(self.all_fixed.env.possible_agents, rows, strict=True):
                out[p][revenue_column] = row["revenue"]
                out[p][service_column] = rows[0]["service_rate"]  # the market's: every row's
        return out

    @property
    def lineups(self) -> list[Lineup]:
        """The reference days' lineups (none for a run without learners)."""
        return [x for x in (self.always_accept, self.all_fixed) if x is not None]

    def bind(self, logs: Path | None) -> None:
        """Bind the out-of-process agents of the reference lineups: each its log
        ``<logs>/<platform>.reference.stderr.log`` (``faults.bind_agents``)."""
        for lineup in self.lineups:
            bind_agents(lineup.agents, logs, role=".reference")

    def take_faults(self, episode: int) -> list[dict[str, Any]]:
        """The faults of the reference days of ``episode`` (phase ``reference``)."""
        return [
            row
            for lineup in self.lineups
            for row in take_faults(lineup.agents, phase=REFERENCE, day=episode)
        ]

    def close(self) -> None:
        """Close the reference lineups' agents."""
        for lineup in self.lineups:
            lineup.close()


def reference_columns(scenario: Scenario) -> tuple[str, ...]:
    """The columns ``References`` add to a scenario's ``metrics.csv``."""
    learners = len(scenario.learners)
    return ((REFERENCE_COLUMN,) if learners else ()) + (ALL_FIXED_COLUMNS if learners >= 2 else ())


def always_accept_revenue(lineup: Lineup, env_seed: int) -> dict[str, float]:
    """Revenue per platform of a greedy day, summed interval by interval as floats."""
    revenue = dict.fromkeys(lineup.env.possible_agents, 0.0)

    def add(k: int, live: list[str], actions: Any, rewards: Any, infos: Any) -> None:
        for p in live:
            revenue[p] += float(infos[p]["revenue"])

    play_day(lineup, [env_seed], on_step=add)
    return revenue


def _always_accept_lineup(scenario: Scenario) -> Lineup:
    """Every learner on always_accept, the rest as configured (a copy: it never changes)."""
    env = make_env(scenario)
    players = {}
    for index, platform in enumerate(env.possible_agents):
        cfg = scenario.platforms[platform]
        if cfg.learn:
            players[platform] = agents.make(
                REFERENCE_AGENT, env.observation_space(platform), env.action_space(platform)
            )
        else:
            players[platform] = build_agent(env, platform, cfg, agent_seed(scenario.seed, index))
    return Lineup(env, players, scenario.focal)


def _all_fixed_lineup(scenario: Scenario) -> Lineup:
    env = make_env(scenario)
    players = {
        p: agents.make(
            "fixed_ratio",
            env.observation_space(p),
            env.action_space(p),
            layout=agent_layout(env),
            ratio=ALL_FIXED_RATIO,
        )
        for p in env.possible_agents
    }
    return Lineup(env, players, scenario.focal)


class Trainer:
    """Training episodes of a group of lineups, lineup k the scenario ``scenarios[k]``.

    Args:
        group: the lineups.
        scenarios: one per lineup (its seed gives the lineup's episode seeds).

    The trainer owns its reference lineups (``close`` closes them); the group is its
    caller's. After each day it takes every agent's faults (``faults.take_faults``) into the
    episode's result, and a lineup with an out-of-process agent has a ``faults`` count in
    every row.
    """

    def __init__(self, group: Group, scenarios: Sequence[Scenario]) -> None:
        if len(scenarios) != len(group.lineups):
            raise ValueError(f"{len(scenarios)} scenarios for {len(group.lineups)} lineups")
        self.group = group
        self.scenarios = list(scenarios)
        self.references = [References(s) for s in self.scenarios]

    def bind_references(self, logs: Sequence[Path | None]) -> None:
        """Bind each lineup's reference agents, their logs in ``logs[k]`` (``References.bind``)."""
        for references, folder in zip(self.references, logs, strict=True):
            references.bind(folder)

    def close(self) -> None:
        """Close the reference lineups' agents (the group is closed by its owner)."""
        for references in self.references:
            references.close()

    def play_episode(self, episode: int) -> list[EpisodeResult]:
        """Play episode ``episode`` on every lineup (learners explore and learn); end each
        lineup's day and return its result."""
        seeds = [episode_seed(s.seed, episode) for s in self.scenarios]
        days = play_day(self.group, seeds, learn=True)
        return [
            self._end_day(k, episode, seed, stats)
            for k, (seed, stats) in enumerate(zip(seeds, days, strict=True))
        ]

    def _end_day(self, k: int, episode: int, seed: int, stats: Any) -> EpisodeResult:
        """The day's rows (with the reference columns), each agent's end of episode."""
        lineup, scenario, references = self.group.lineups[k], self.scenarios[k], self.references[k]
        extra = references.day(seed)
        taken = set(RUNNER_COLUMNS)
        rows = []
        for p, row in zip(lineup.env.possible_agents, stats.day_rows(), strict=True):
            cfg = scenario.platforms[p]
            head = {"episode": episode, "platform": p, "agent": cfg.agent, "learn": cfg.learn}
            row = {**head, "env_seed": seed, **row, **extra[p]}
            agent_stats = stats.mean_stats(p)
            agent_stats.update(lineup.agents[p].end_episode() or {})
            for key, value in agent_stats.items():
                # An agent's statistic never overwrites a market or runner column.
                row[f"agent_{key}" if key in taken else key] = _scalar(value)
            rows.append(row)
        # After end_episode: an agent's end of day can fault too (interval -1).
        faults = take_faults(lineup.agents, phase=TRAIN, day=episode)
        if any_out_of_process(lineup.agents):
            counts = count_by_platform(faults)
            for row in rows:
                row[FAULTS_COLUMN] = counts.get(row["platform"], 0)
        faults += references.take_faults(episode)
        return EpisodeResult(episode, seed, rows, stats.traces(), dict(stats.actions), faults)


class Observer:
    """What watches training (``train``): told of every episode and of the loop's end."""

    def episode_done(self, results: list[EpisodeResult]) -> None:
        """One episode finished on every lineup (``results``, one per lineup)."""

    def run_done(self) -> None:
        """Every episode asked for was played."""


def train(
    trainer: Trainer,
    episodes: range,
    observers: Sequence[Observer] = (),
    stop: StopRequests | None = None,
) -> bool:
    """Play ``episodes`` and tell ``observers`` of each, in order.

    Returns:
        Whether a stop request (``stop.requested``) ended the loop; it is checked after the
        observers have seen the episode in flight and after the end of the run.
    """
    for episode in episodes:
        results = trainer.play_episode(episode)
        for observer in observers:
            observer.episode_done(results)
        if stop is not None and stop.requested:
            return True
    for observer in observers:
        observer.run_done()
    return stop is not None and bool(stop.requested)


class Progress(Observer):
    """A tqdm progress bar on stderr over a run's episodes, with the focal platform's revenue
    (the mean over seeds when a group has several lineups)."""

    def __init__(self, scenario: Scenario, lineups: int, start: int, total: int, enabled: bool):
        self.focal = scenario.focal
        self.lineups = lineups
        name = scenario.name if lineups == 1 else f"{scenario.name} x {lineups} seeds"
        self.bar = tqdm(
            total=total,
            initial=start,
            desc=name,
            unit="episode",
            disable=not enabled,
            dynamic_ncols=True,
        )
        self.revenues: list[float] = []

    def episode_done(self, results: list[EpisodeResult]) -> None:
        if self.lineups == 1:
            revenue = results[0].revenue(self.focal)
            self.revenues.append(revenue)
            text = f"{self.focal} revenue {revenue:.1f} (mean {np.mean(self.revenues):.1f})"
            self.bar.set_postfix_str(text, refresh=False)
        else:
            revenue = statistics.fmean(r.revenue(self.focal) for r in results)
            self.bar.set_postfix_str(f"{self.focal} revenue {revenue:.1f} (mean over seeds)")
        self.bar.update()

    def notice(self, message: str) -> None:
        """Print a line above the bar (tqdm.write keeps the bar intact), on stderr."""
        tqdm.write(message, file=sys.stderr)

    def close(self) -> None:
        self.bar.close()


def _scalar(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value
