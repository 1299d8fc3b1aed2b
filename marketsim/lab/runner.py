"""Play a scenario: one env, one agent per platform, episodes written as they finish.

A run folder holds (``docs/outputs.md`` documents every column and array):

- ``config.yaml``: the resolved scenario, written first; ``marketsim run config.yaml`` repeats
  the run.
- ``metrics.csv``: one row per episode and platform, appended and flushed after each episode,
  so an interruption loses only the episode in progress.
- ``traces.npz``: per-interval curves (supply, orders, match rates, the focal platform's
  action), averaged over the episodes so far, and the focal action of the last episode;
  rewritten after each episode.
- ``report.md`` and its PNG figures (``marketsim.lab.reports.run``), written at the end.

Seeds (``marketsim.lab.scenario.episode_seed`` and ``agent_seed``): the env of episode e is reset
with a seed drawn from ``SeedSequence(seed, spawn_key=(0, e))``; the agent of the k-th platform
gets ``SeedSequence(seed, spawn_key=(1, k))``. Episode e therefore shows the same order
arrivals to every scenario with the same root seed, whatever its policies (common random
numbers), and a platform's generators do not depend on what the others draw.

Learning platforms (``learn: true``) explore and learn: ``act(obs, explore=True)``, then one
``observe`` per interval, each one update (Algorithm 1). For them the folder also holds:

- ``actions/<platform>.npy``: float16 (episodes, T, cells), the actions played, rewritten after
  each episode (the report's policy-evolution figure);
- the column ``always_accept_revenue`` of ``metrics.csv``: what the platform earns on the same
  episode seed when every learning platform plays ``always_accept`` instead (one rule-based day
  per episode, ~0.1 s), the level the learning curve is compared with;
- ``evaluation.csv``: the greedy evaluation at the end (``marketsim.lab.evaluation``).

Checkpoints (``marketsim.lab.checkpoints``, ``docs/training.md``): every ``checkpoint_every``
episodes, after each episode count of ``training.keep_checkpoints`` (kept for good), at the
end, and on SIGINT or SIGTERM (after the episode in flight), every platform's
agent (its own ``save``) and the runner's state go to ``checkpoints/ep-<E>/``. ``resume_run``
restores the newest complete one, cuts ``metrics.csv``, ``traces.npz`` and the action logs
back to it and plays on; env seeds derive from (seed, episode), so the continuation equals an
uninterrupted run byte for byte.

The run is a ``Runner`` with one method per step of an episode (``play_episode``, ``record``,
``checkpoint``), and ``prepare`` / ``restore`` to start fresh or from a checkpoint. The run
folder's file names, columns and writers are in ``marketsim.lab.rundir``.

Length (about 600 lines, 40 of them this docstring): one class whose steps share its state
(the env, the agents, the writers, the reference day, the stop requests); the verbs that start
and resume a run are in ``marketsim.lab.runs``, the folder's files in ``marketsim.lab.rundir``.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import threading
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from tqdm import tqdm

import agents
from marketsim.lab.checkpoints import (
    Checkpoint,
    due,
    prune,
    write_checkpoint,
)
from marketsim.lab.lineup import build_agent, load_checked
from marketsim.lab.rollout import set_torch_threads
from marketsim.lab.rundir import (
    ACTIONS_DIR,
    METRIC_COLUMNS,
    METRICS_FILE,
    REFERENCE_COLUMN,
    RUN_FILES,
    TRACES_FILE,
    ActionLog,
    DayLog,
    MetricsWriter,
    ResumeError,
    TraceAccumulator,
    write_config,
)
from marketsim.lab.scenario import Scenario, make_env
from marketsim.lab.seeding import agent_seed, episode_seed

RUNNER_ARRAYS = "runner.npz"  # in a checkpoint: the running sums of traces.npz
RUNNER_STATE_VERSION = 1
REFERENCE_AGENT = "always_accept"


class RunDirError(ValueError):
    """The output folder cannot take a new run (it already holds one, or is a file)."""


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during a run, after the finished episodes were written.

    Attributes:
        run_dir: the run folder.
        episodes_done: episodes fully written to ``metrics.csv``.
        checkpoint: episodes of the newest complete checkpoint (where ``--resume`` continues),
            or None if there is none yet.
        during: ``"training"`` or ``"evaluation"`` (the end-of-run greedy evaluation).
    """

    def __init__(
        self,
        run_dir: Path,
        episodes_done: int,
        checkpoint: int | None = None,
        during: str = "training",
    ) -> None:
        super().__init__(f"interrupted after {episodes_done} episode(s); results in {run_dir}")
        self.run_dir = run_dir
        self.episodes_done = episodes_done
        self.checkpoint = checkpoint
        self.during = during


@dataclasses.dataclass
class EpisodeResult:
    """What one episode produced.

    Attributes:
        episode: 0-based episode index.
        env_seed: the seed the env was reset with.
        rows: one ``metrics.csv`` row per platform, in platform order.
        traces: per-interval arrays of this episode (see ``TraceAccumulator``).
        actions: (T, N) actions of each learning platform (see ``ActionLog``).
    """

    episode: int
    env_seed: int
    rows: list[dict[str, Any]]
    traces: dict[str, np.ndarray]
    actions: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Day:
    """A day in play (``Runner.begin_day``).

    Attributes:
        episode: 0-based episode index.
        seed: the seed the env was reset with.
        obs: the live platforms' current observations.
        log: the day's record so far.
        live: the platforms still in the day (empty once it is over).
    """

    episode: int
    seed: int
    obs: dict[str, np.ndarray]
    log: DayLog
    live: list[str]


class Runner:
    """Plays a scenario's episodes and writes them to a run folder.

    Args:
        scenario: the validated scenario (its ``training.episodes`` is the default budget).
        run_dir: the run folder; must not already hold a run (unless restored with
            ``restore``).
        progress: show a tqdm progress bar on stderr.
        threads: torch threads for the learners (default: ``DEFAULT_THREADS``, or on
            ``restore`` the number the checkpoint was written with). Set once here, never by
            agents: results are bit-for-bit reproducible only at one thread count.
        checkpoint_every: episodes between checkpoints (default: the scenario's
            ``training.checkpoint_every``; 0 = only at the end and on a signal).
        handle_signals: on SIGINT / SIGTERM finish the episode, checkpoint and raise
            ``RunInterrupted``; a second signal stops at once. Only in the main thread.
    """

    def __init__(
        self,
        scenario: Scenario,
        run_dir: str | Path,
        *,
        progress: bool = True,
        threads: int | None = None,
        checkpoint_every: int | None = None,
        handle_signals: bool = True,
    ) -> None:
        self.scenario = scenario
        self.run_dir = Path(run_dir)
        self.progress = progress
        self.threads = threads
        every = scenario.training.checkpoint_every if checkpoint_every is None else checkpoint_every
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ValueError(f"checkpoint_every must be an integer >= 0, got {every!r}")
        self.checkpoint_every = every
        self.kept_checkpoints = frozenset(scenario.training.keep_checkpoints)
        self.handle_signals = handle_signals
        self.episodes_done = 0
        self.last_checkpoint: int | None = None  # episodes of the newest checkpoint written
        self.env: Any = None
        self.agents: dict[str, Any] = {}
        self.metrics: MetricsWriter | None = None
        self.traces: TraceAccumulator | None = None
        self.actions: ActionLog | None = None
        # The always-accept reference day of learning runs: its own env and agents, so it
        # neither draws from nor changes the state of the lineup that trains.
        self.reference_env: Any = None
        self.reference_agents: dict[str, Any] = {}

    @property
    def learners(self) -> tuple[str, ...]:
        """The learning platforms."""
        return self.scenario.learners

    # --- set-up -----------------------------------------------------------------------------

    def prepare(self) -> None:
        """Check and create the run folder, write ``config.yaml``, build the env and agents."""
        check_run_dir(self.run_dir)
        # Env and agents first: if one fails (a checkpoint of the wrong kind), no folder is left
        # behind to block the next attempt.
        self._set_threads(self.threads)
        self.env = make_env(self.scenario)
        for index, platform in enumerate(self.env.possible_agents):
            cfg = self.scenario.platforms[platform]
            seed = agent_seed(self.scenario.seed, index)
            self.agents[platform] = build_agent(self.env, platform, cfg, seed)
        self._build_reference()

        self.run_dir.mkdir(parents=True, exist_ok=True)
        write_config(self.run_dir, self.scenario)
        columns = (*METRIC_COLUMNS, REFERENCE_COLUMN) if self.learners else METRIC_COLUMNS
        self.metrics = MetricsWriter(self.run_dir / METRICS_FILE, columns)
        self.traces = TraceAccumulator(self._trace_meta())
        self.actions = ActionLog(
            self.run_dir / ACTIONS_DIR, self.learners, (int(self.env.horizon), self._n_cells())
        )
        self.actions.save()

    def restore(self, checkpoint: Checkpoint) -> None:
        """Continue from ``checkpoint`` in the existing run folder.

        Loads every platform's agent from the checkpoint, cuts ``metrics.csv`` and the action
        logs back to its episodes, restores the traces' running sums (and rewrites
        ``traces.npz``), and removes newer, incomplete or temporary checkpoint folders.

        Raises:
            ResumeError: the checkpoint does not fit the scenario or the run folder.
        """

        state = checkpoint.state
        if state.get("version") != RUNNER_STATE_VERSION:
            raise ResumeError(
                f"{checkpoint.path}: runner state version {state.get('version')!r}, "
                f"this version reads {RUNNER_STATE_VERSION}"
            )
        recorded = state.get("platforms", {})
        if list(recorded) != list(self.scenario.platforms):
            raise ResumeError(
                f"{checkpoint.path}: holds platforms {', '.join(recorded)}, "
                f"the scenario has {', '.join(self.scenario.platforms)}"
            )
        self._set_threads(self.threads if self.threads is not None else state.get("threads"))
        self.env = make_env(self.scenario)
        for platform, cfg in self.scenario.platforms.items():
            entry = recorded[platform]
            if entry["agent"] != cfg.agent or entry["learn"] != cfg.learn:
                raise ResumeError(
                    f"{checkpoint.path}: {platform} was {entry['agent']} (learn: "
                    f"{entry['learn']}), the scenario says {cfg.agent} (learn: {cfg.learn})"
                )
            try:
                agent = load_checked(checkpoint.path / entry["file"], cfg.agent, self.env, platform)
            except ValueError as err:
                raise ResumeError(str(err)) from None
            self.agents[platform] = agent
        self._build_reference()

        episodes = checkpoint.episodes
        self.metrics = MetricsWriter(self.run_dir / METRICS_FILE, state["metrics_columns"])
        self.metrics.truncate(episodes, len(self.scenario.platforms), state["metrics_columns"])
        self.traces = TraceAccumulator(self._trace_meta())
        self.traces.load_state(checkpoint.path / RUNNER_ARRAYS)
        self.traces.save(self.run_dir / TRACES_FILE)
        self.actions = ActionLog(
            self.run_dir / ACTIONS_DIR, self.learners, (int(self.env.horizon), self._n_cells())
        )
        self.actions.truncate(episodes)
        prune(self.run_dir, newer_than=episodes, kept=self.kept_checkpoints)
        self.episodes_done = episodes
        self.last_checkpoint = episodes

    def _set_threads(self, threads: int | None) -> None:
        self.threads = set_torch_threads(self.scenario, threads)

    def _n_cells(self) -> int:
        return int(self.env.grid.n_cells)

    def _trace_meta(self) -> dict[str, np.ndarray]:
        grid = self.env.grid
        return {
            "platforms": np.array(self.env.possible_agents),
            "focal": np.array(self.scenario.focal),
            "cells": np.array(grid.cells),
            "ring": np.asarray(grid.ring),
            "interval_minutes": np.array(self.env.interval_minutes),
            "hours": np.arange(self.env.horizon) * self.env.interval_minutes / 60.0,
        }

    def _build_reference(self) -> None:
        """The reference lineup: every learner on always_accept, the rest as configured."""
        if not self.learners:
            return

        self.reference_env = make_env(self.scenario)
        env = self.reference_env
        for index, platform in enumerate(env.possible_agents):
            cfg = self.scenario.platforms[platform]
            if cfg.learn:
                agent = agents.make(
                    REFERENCE_AGENT, env.observation_space(platform), env.action_space(platform)
                )
            else:  # a copy of the platform's own (non-learning) agent: it never changes
                agent = build_agent(env, platform, cfg, agent_seed(self.scenario.seed, index))
            self.reference_agents[platform] = agent

    # --- one episode ------------------------------------------------------------------------

    def play_episode(self, episode: int) -> EpisodeResult:
        """Play episode ``episode`` (0-based): learners explore and learn, the rest just act."""
        day = self.begin_day(episode)
        while day.live:
            moves = self.step_day(day, self.day_actions(day))
            for p, move in moves.items():
                # Algorithm 1: store the transition and run one update per interval.
                day.log.add_stats(p, self.agents[p].observe(**move))
        return self.end_day(day)

    # The steps of ``play_episode``, which ``marketsim.lab.seeds`` interleaves across seeds.

    def begin_day(self, episode: int) -> Day:
        """Reset the env with episode ``episode``'s seed and start every agent's day."""
        env = self.env
        seed = episode_seed(self.scenario.seed, episode)
        obs, _ = env.reset(seed=seed)
        for agent in self.agents.values():
            agent.begin_episode()
        log = DayLog(
            list(env.possible_agents),
            int(env.horizon),
            env.grid.n_cells,
            self.scenario.focal,
            tracked=self.learners,
        )
        return Day(episode, seed, obs, log, list(env.agents))

    def day_actions(
        self, day: Day, given: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Every live platform's action: ``given`` ones as they are, the others from their
        agents (learners exploring)."""
        given = given or {}
        platforms = self.scenario.platforms
        return {
            p: given[p]
            if p in given
            else self.agents[p].act(day.obs[p], explore=platforms[p].learn)
            for p in day.live
        }

    def step_day(self, day: Day, actions: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
        """One ``env.step`` with ``actions``, logged; returns each learning platform's
        transition as the keyword arguments of its ``observe``."""
        next_obs, rewards, terms, truncs, infos = self.env.step(actions)
        moves = {}
        for p in day.live:
            if not self.scenario.platforms[p].learn:
                continue
            move = {
                "obs": day.obs[p],
                "action": actions[p],
                "reward": float(rewards[p]),
                "next_obs": next_obs.get(p, day.obs[p]),  # the env may drop finished agents' obs
                "terminated": bool(terms[p]),
                "truncated": bool(truncs[p]),
            }
            if self.agents[p].uses_reward_by_cell:
                move["reward_by_cell"] = infos[p]["revenue_by_cell"]
            moves[p] = move
        day.log.add_step(actions, rewards, infos)
        day.obs = next_obs
        day.live = list(self.env.agents)
        return moves

    def end_day(self, day: Day) -> EpisodeResult:
        """The day's rows (with the always-accept reference of learning runs), each agent's
        end of episode."""
        env, scenario, episode = self.env, self.scenario, day.episode
        reference = self.play_reference(episode) if self.learners else {}
        rows = []
        for p, row in zip(env.possible_agents, day.log.day_rows(), strict=True):
            cfg = scenario.platforms[p]
            head = {"episode": episode, "platform": p, "agent": cfg.agent, "learn": cfg.learn}
            row = {**head, "env_seed": day.seed, **row}
            if cfg.learn:
                row[REFERENCE_COLUMN] = reference[p]
            stats = day.log.mean_stats(p)
            stats.update(self.agents[p].end_episode() or {})
            for key, value in stats.items():
                # An agent's statistic never overwrites a market or runner column.
                taken = key in METRIC_COLUMNS or key == REFERENCE_COLUMN
                row[f"agent_{key}" if taken else key] = _scalar(value)
            rows.append(row)
        return EpisodeResult(
            episode=episode,
            env_seed=day.seed,
            rows=rows,
            traces=day.log.traces(),
            actions=dict(day.log.actions),
        )

    def play_reference(self, episode: int) -> dict[str, float]:
        """Revenue per platform on episode ``episode``'s seed with every learning platform on
        always_accept (the others as configured): the level a learning curve is compared with.
        The day is rule-based where the scenario is, so it costs ~0.1 s."""
        env = self.reference_env
        obs, _ = env.reset(seed=episode_seed(self.scenario.seed, episode))
        for agent in self.reference_agents.values():
            agent.begin_episode()
        revenue = dict.fromkeys(env.possible_agents, 0.0)
        while env.agents:
            live = list(env.agents)
            actions = {p: self.reference_agents[p].act(obs[p], explore=False) for p in live}
            obs, _, _, _, infos = env.step(actions)
            for p in live:
                revenue[p] += float(infos[p]["revenue"])
        return revenue

    def record(self, result: EpisodeResult) -> None:
        """Append the episode's rows to ``metrics.csv``, refresh ``traces.npz`` and the
        action logs."""
        assert self.metrics is not None and self.traces is not None and self.actions is not None
        self.metrics.append(result.rows)
        self.traces.add(result.traces)
        self.traces.save(self.run_dir / TRACES_FILE)
        if result.actions:
            self.actions.add(result.actions)
            self.actions.save()
        self.episodes_done += 1

    def checkpoint(self) -> Checkpoint:
        """Save everything a continuation needs to ``checkpoints/ep-<episodes done>/``.

        Every platform's agent through its own ``save`` (a learner's networks, optimisers,
        replay buffer, noise schedule, counters and generators), then the runner's arrays and
        state. Written atomically; the last two complete checkpoints are kept.
        """
        assert self.metrics is not None and self.traces is not None
        traces = self.traces

        def fill(folder: Path) -> None:
            for platform, agent in self.agents.items():
                agent.save(folder / platform)
            traces.save_state(folder / RUNNER_ARRAYS)

        state = {
            "version": RUNNER_STATE_VERSION,
            "metrics_columns": list(self.metrics.columns),
            "threads": self.threads,
            "platforms": {
                p: {"agent": cfg.agent, "learn": cfg.learn, "file": p}
                for p, cfg in self.scenario.platforms.items()
            },
            "written": datetime.now().isoformat(timespec="seconds"),
        }
        saved = write_checkpoint(
            self.run_dir, self.episodes_done, fill, state, kept=self.kept_checkpoints
        )
        self.last_checkpoint = saved.episodes
        return saved

    def checkpoint_due(self) -> bool:
        """Whether the schedule asks for a checkpoint after the episodes done
        (``checkpoint_every``, ``training.keep_checkpoints``)."""
        return due(self.episodes_done, self.checkpoint_every, self.kept_checkpoints)

    # --- the loop ---------------------------------------------------------------------------

    def run(self, episodes: int, start: int | None = None) -> Path:
        """Play and record ``episodes`` episodes from ``start`` (default: the episodes done).

        Checkpoints every ``checkpoint_every`` episodes and after the last one.

        Raises:
            RunInterrupted: on SIGINT / SIGTERM. The first signal lets the episode in flight
                finish, then checkpoints; a second one stops at once (the episode in flight
                is lost, and ``--resume`` continues from the newest checkpoint).
        """
        if self.env is None:
            self.prepare()
        start = self.episodes_done if start is None else start
        focal = self.scenario.focal
        bar = tqdm(
            total=start + episodes,
            initial=start,
            desc=self.scenario.name,
            unit="episode",
            disable=not self.progress,
            dynamic_ncols=True,
        )
        revenues: list[float] = []
        # tqdm.write keeps the bar intact; stderr, where the bar and the final message go.
        stop = StopRequests(self.handle_signals, notice=lambda m: tqdm.write(m, file=sys.stderr))
        try:
            with stop:
                for episode in range(start, start + episodes):
                    result = self.play_episode(episode)
                    self.record(result)
                    revenue = next(r["revenue"] for r in result.rows if r["platform"] == focal)
                    revenues.append(revenue)
                    bar.set_postfix_str(
                        f"{focal} revenue {revenue:.1f} (mean {np.mean(revenues):.1f})",
                        refresh=False,
                    )
                    bar.update()
                    if stop.requested or self.checkpoint_due():
                        self.checkpoint()
                    if stop.requested:
                        raise RunInterrupted(self.run_dir, self.episodes_done, self.last_checkpoint)
                if self.last_checkpoint != self.episodes_done:
                    self.checkpoint()  # the end of the run
                if stop.requested:  # a signal while the last checkpoint was being written
                    raise RunInterrupted(self.run_dir, self.episodes_done, self.last_checkpoint)
        except RunInterrupted:
            raise
        except KeyboardInterrupt:
            raise RunInterrupted(self.run_dir, self.episodes_done, self.last_checkpoint) from None
        finally:
            bar.close()
        return self.run_dir


class StopRequests:
    """SIGINT / SIGTERM handling of a run: the first signal asks the loop to stop after the
    episode in flight (``requested``); a second raises KeyboardInterrupt at once.

    Installed only in the main thread (Python delivers signals there), and the previous
    handlers come back on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool, notice: Callable[[str], Any]) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.notice = notice
        self.requested: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequests:
        if self.enabled:
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt
        self.requested = signum
        self.notice(
            f"marketsim: {signal.Signals(signum).name}: finishing the episode in flight, then "
            "saving a checkpoint (Ctrl-C again stops at once)"
        )


def check_run_dir(path: Path) -> None:
    """Refuse a folder that already holds a run: its results would be overwritten.

    An empty or unrelated existing folder is fine; only the run's own file names matter.
    """
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path} exists and is not a folder")
    if path.is_dir():
        held = [name for name in RUN_FILES if (path / name).exists()]
        if held:
            raise RunDirError(
                f"{path} already holds a run ({', '.join(held)}); "
                "choose another output folder, nothing was changed"
            )


def _scalar(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value
