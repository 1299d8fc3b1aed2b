"""A run: a scenario's lineups trained in lockstep, each into its run folder.

A single run is a group of one lineup and one run folder; ``marketsim run --seeds`` is a group
of one lineup per seed, each with its run folder ``seed-<k>/`` in the seeds folder
(``marketsim.lab.rundir.SEEDS_FILE`` marks it). Both are a ``Runner``: ``prepare`` (or
``restore``) builds the lineups and the folders, ``run`` drives ``training.train`` with the
folders' writers, the progress bar and the checkpoints as its observers, and SIGINT / SIGTERM
as its stop requests (``signals``).

A run folder holds (``docs/outputs.md`` documents every column and array):

- ``config.yaml``: the resolved scenario, written first; ``marketsim run config.yaml`` repeats
  the run.
- ``metrics.csv``: one row per episode and platform, appended and flushed after each episode,
  so an interruption loses only the episode in progress. Learning runs add the reference
  columns (``training.References``).
- ``traces.npz``: per-interval curves averaged over the episodes so far, rewritten after each.
- ``actions/<platform>.npy``: the actions each learning platform played.
- ``faults.csv`` and ``logs/``: only with out-of-process agents (``marketsim.lab.faults``):
  every fault, appended as days finish, and each such agent's stderr. Their rows in
  ``metrics.csv`` then count the day's faults (``faults``).
- ``evaluation.csv`` (``marketsim.lab.evaluation``) and ``report.md`` with its figures
  (``marketsim.lab.reports.run``), written at the end.

Seeds (``marketsim.lab.scenario``): the env of episode e is reset with ``episode_seed(seed,
e)``; the agent of the k-th platform gets ``agent_seed(seed, k)``.

Checkpoints (``marketsim.lab.checkpoints``, ``docs/training.md``): every ``checkpoint_every``
episodes, after each episode count of ``training.keep_checkpoints`` (kept for good), at the
end, and on SIGINT or SIGTERM (after the episode in flight), every platform's agent (its own
``save``) and the runner's state go to ``checkpoints/ep-<E>/`` of every folder, at the same
episodes. ``restore`` continues from them, cutting ``metrics.csv``, ``traces.npz`` and the
action logs back; env seeds derive from (seed, episode), so the continuation equals an
uninterrupted run byte for byte. The verbs that start and resume runs are in
``marketsim.lab.runs``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from marketsim.files import write_text_atomic
from marketsim.lab.checkpoints import Checkpoint, due, prune, write_checkpoint
from marketsim.lab.engine import Group, Lineup, build_lineup, set_torch_threads
from marketsim.lab.faults import (
    FAULTS_COLUMN,
    FAULTS_FILE,
    LOGS_DIR,
    FaultLog,
    any_out_of_process,
    bind_agents,
    close_agents,
)
from marketsim.lab.lineup import load_checked, trust
from marketsim.lab.rundir import (
    ACTIONS_DIR,
    METRIC_COLUMNS,
    METRICS_FILE,
    RUN_FILES,
    SEEDS_FILE,
    SEEDS_VERSION,
    TRACES_FILE,
    ActionLog,
    MetricsWriter,
    ResumeError,
    TraceAccumulator,
    seed_dir,
    write_config,
)
from marketsim.lab.scenario import Scenario, make_env
from marketsim.lab.signals import RunInterrupted, StopRequests
from marketsim.lab.training import (
    EpisodeResult,
    Observer,
    Progress,
    Trainer,
    reference_columns,
    train,
)

RUNNER_ARRAYS = "runner.npz"  # in a checkpoint: the running sums of traces.npz
RUNNER_STATE_VERSION = 1


class RunDirError(ValueError):
    """The output folder cannot take a new run (it already holds one, or is a file)."""


class RunFolder:
    """One lineup's run folder and its writers (``metrics.csv``, ``traces.npz``, ``actions/``,
    ``faults.csv``).

    Args:
        scenario: the lineup's scenario.
        run_dir: the folder.
    """

    def __init__(self, scenario: Scenario, run_dir: Path) -> None:
        self.scenario = scenario
        self.run_dir = run_dir
        self.episodes_done = 0
        self.last_checkpoint: int | None = None  # episodes of the newest checkpoint written
        self.metrics: MetricsWriter | None = None
        self.traces: TraceAccumulator | None = None
        self.actions: ActionLog | None = None
        self.faults = FaultLog(run_dir / FAULTS_FILE)

    @property
    def logs(self) -> Path:
        """The folder of the out-of-process agents' logs (created when one is bound)."""
        return self.run_dir / LOGS_DIR

    def create(self, lineup: Lineup) -> None:
        """Create the folder, write ``config.yaml`` and start the writers."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        write_config(self.run_dir, self.scenario)
        columns = (*METRIC_COLUMNS, *reference_columns(self.scenario))
        if any_out_of_process(lineup.agents):
            columns += (FAULTS_COLUMN,)
        self.metrics = MetricsWriter(self.run_dir / METRICS_FILE, columns)
        self.traces = TraceAccumulator(self._trace_meta(lineup.env))
        self.actions = ActionLog(self.run_dir / ACTIONS_DIR, self.scenario.learners, _shape(lineup))
        self.actions.save()

    def load(self, checkpoint: Checkpoint) -> Lineup:
        """The lineup of ``checkpoint``, every platform's agent loaded from it.

        Raises:
            ResumeError: the checkpoint does not fit the scenario.
        """
        state, scenario = checkpoint.state, self.scenario
        if state.get("version") != RUNNER_STATE_VERSION:
            raise ResumeError(
                f"{checkpoint.path}: runner state version {state.get('version')!r}, "
                f"this version reads {RUNNER_STATE_VERSION}"
            )
        recorded = state.get("platforms", {})
        if list(recorded) != list(scenario.platforms):
            raise ResumeError(
                f"{checkpoint.path}: holds platforms {', '.join(recorded)}, "
                f"the scenario has {', '.join(scenario.platforms)}"
            )
        env = make_env(scenario)
        players = {}
        for platform, cfg in scenario.platforms.items():
            entry = recorded[platform]
            if entry["agent"] != cfg.agent or entry["learn"] != cfg.learn:
                raise ResumeError(
                    f"{checkpoint.path}: {platform} was {entry['agent']} (learn: "
                    f"{entry['learn']}), the scenario says {cfg.agent} (learn: {cfg.learn})"
                )
            try:
                players[platform] = load_checked(
                    checkpoint.path / entry["file"], cfg.agent, env, platform, trusted=trust(cfg)
                )
            except ValueError as err:
                raise ResumeError(str(err)) from None
        return Lineup(env, players, scenario.focal, scenario.learners)

    def cut_back(self, checkpoint: Checkpoint, lineup: Lineup, kept: frozenset[int]) -> None:
        """Cut ``metrics.csv`` and the action logs back to ``checkpoint``'s episodes, restore
        the traces' running sums (and rewrite ``traces.npz``), and remove newer, incomplete or
        temporary checkpoint folders.

        Raises:
            ResumeError: the files hold fewer episodes than the checkpoint.
        """
        state, episodes = checkpoint.state, checkpoint.episodes
        self.metrics = MetricsWriter(self.run_dir / METRICS_FILE, state["metrics_columns"])
        self.metrics.truncate(episodes, len(self.scenario.platforms), state["metrics_columns"])
        self.traces = TraceAccumulator(self._trace_meta(lineup.env))
        self.traces.load_state(checkpoint.path / RUNNER_ARRAYS)
        self.traces.save(self.run_dir / TRACES_FILE)
        self.actions = ActionLog(self.run_dir / ACTIONS_DIR, self.scenario.learners, _shape(lineup))
        self.actions.truncate(episodes)
        self.faults.cut_back(episodes)
        prune(self.run_dir, newer_than=episodes, kept=kept)
        self.episodes_done = episodes
        self.last_checkpoint = episodes

    def record(self, result: EpisodeResult) -> None:
        """Append the episode's rows to ``metrics.csv``, refresh ``traces.npz`` and the
        action logs."""
        assert self.metrics is not None and self.traces is not None and self.actions is not None
        self.metrics.append(result.rows)
        self.faults.append(result.faults)
        self.traces.add(result.traces)
        self.traces.save(self.run_dir / TRACES_FILE)
        if result.actions:
            self.actions.add(result.actions)
            self.actions.save()
        self.episodes_done += 1

    def checkpoint(self, lineup: Lineup, threads: int | None, kept: frozenset[int]) -> None:
        """Save everything a continuation needs to ``checkpoints/ep-<episodes done>/``.

        Every platform's agent through its own ``save`` (a learner's networks, optimisers,
        replay buffer, noise schedule, counters and generators), then the runner's arrays and
        state. Written atomically; the last two complete checkpoints are kept.
        """
        assert self.metrics is not None and self.traces is not None
        traces = self.traces

        def fill(folder: Path) -> None:
            for platform, agent in lineup.agents.items():
                agent.save(folder / platform)
            traces.save_state(folder / RUNNER_ARRAYS)

        state = {
            "version": RUNNER_STATE_VERSION,
            "metrics_columns": list(self.metrics.columns),
            "threads": threads,
            "platforms": {
                p: {"agent": cfg.agent, "learn": cfg.learn, "file": p}
                for p, cfg in self.scenario.platforms.items()
            },
            "written": datetime.now().isoformat(timespec="seconds"),
        }
        saved = write_checkpoint(self.run_dir, self.episodes_done, fill, state, kept=kept)
        self.last_checkpoint = saved.episodes

    def _trace_meta(self, env: Any) -> dict[str, np.ndarray]:
        grid = env.grid
        return {
            "platforms": np.array(env.possible_agents),
            "focal": np.array(self.scenario.focal),
            "cells": np.array(grid.cells),
            "ring": np.asarray(grid.ring),
            "interval_minutes": np.array(env.interval_minutes),
            "hours": np.arange(env.horizon) * env.interval_minutes / 60.0,
        }


def _shape(lineup: Lineup) -> tuple[int, int]:
    return (int(lineup.env.horizon), int(lineup.env.grid.n_cells))


class Runner:
    """Plays a scenario's episodes on one lineup, or one per seed, and writes the run folders.

    Args:
        scenario: the validated scenario (its ``training.episodes`` is the default budget).
        out_dir: the run folder; with ``seeds``, the seeds folder (one run folder per seed).
            Must not already hold a run (unless restored with ``restore``).
        seeds: None for a single run; else the seeds, each replacing the scenario's seed.
        progress: show a tqdm progress bar on stderr.
        threads: torch threads for the learners (default: ``engine.DEFAULT_THREADS``, or on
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
        out_dir: str | Path,
        *,
        seeds: Sequence[int] | None = None,
        progress: bool = True,
        threads: int | None = None,
        checkpoint_every: int | None = None,
        handle_signals: bool = True,
    ) -> None:
        if seeds is not None and not seeds:
            raise ValueError("a run over seeds needs at least one seed")
        if checkpoint_every is not None and checkpoint_every != scenario.training.checkpoint_every:
            scenario = scenario.with_({"training.checkpoint_every": checkpoint_every})
        self.scenario = scenario
        self.out_dir = Path(out_dir)
        self.seeds = None if seeds is None else list(seeds)
        self.progress = progress
        self.threads = threads
        self.checkpoint_every = scenario.training.checkpoint_every
        self.kept_checkpoints = frozenset(scenario.training.keep_checkpoints)
        self.handle_signals = handle_signals
        if self.seeds is None:
            self.folders = [RunFolder(scenario, self.out_dir)]
        else:
            self.folders = [
                RunFolder(scenario.with_(seed=s), seed_dir(self.out_dir, s)) for s in self.seeds
            ]
        self.lineups: list[Lineup] = []
        self.group: Group | None = None
        self.trainer: Trainer | None = None

    @property
    def episodes_done(self) -> int:
        """Episodes every folder has recorded."""
        return self.folders[0].episodes_done

    @property
    def last_checkpoint(self) -> int | None:
        """Episodes of the newest checkpoint written (the last folder's is written last)."""
        return self.folders[-1].last_checkpoint

    @property
    def run_dirs(self) -> list[Path]:
        """The run folders (one per seed)."""
        return [folder.run_dir for folder in self.folders]

    def prepare(self) -> None:
        """Check and create the run folders, write ``config.yaml``, build the lineups."""
        if self.seeds is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            data = {"version": SEEDS_VERSION, "seeds": self.seeds, "scenario": self.scenario.name}
            write_text_atomic(self.out_dir / SEEDS_FILE, json.dumps(data, indent=2) + "\n")
        for folder in self.folders:
            check_run_dir(folder.run_dir)
            # The lineup first: if it fails (a checkpoint of the wrong kind), no folder is left
            # behind to block the next attempt.
            self.threads = set_torch_threads(folder.scenario, self.threads)
            lineup = build_lineup(folder.scenario)
            folder.create(lineup)
            self.lineups.append(lineup)
        self._start()

    def restore(self, checkpoints: Sequence[Checkpoint]) -> None:
        """Continue from ``checkpoints`` (one per run folder, all after the same episodes) in
        the existing folders.

        Raises:
            ResumeError: a checkpoint does not fit the scenario or its run folder.
        """
        for folder, checkpoint in zip(self.folders, checkpoints, strict=True):
            given = self.threads if self.threads is not None else checkpoint.state.get("threads")
            self.threads = set_torch_threads(folder.scenario, given)
            lineup = folder.load(checkpoint)
            folder.cut_back(checkpoint, lineup, self.kept_checkpoints)
            self.lineups.append(lineup)
        self._start()

    def _start(self) -> None:
        """The group and its trainer, every out-of-process agent bound to its log in its
        run folder: the same after ``prepare`` and after ``restore``."""
        for folder, lineup in zip(self.folders, self.lineups, strict=True):
            bind_agents(lineup.agents, folder.logs)
        self.group = Group(self.lineups)
        self.trainer = Trainer(self.group, [folder.scenario for folder in self.folders])
        self.trainer.bind_references([folder.logs for folder in self.folders])

    def close(self) -> None:
        """Close every agent of the lineups and of their reference days (child processes
        of out-of-process agents). Safe twice; the verbs call it however the run ends."""
        try:
            if self.trainer is not None:
                self.trainer.close()
        finally:
            close_agents(agent for lineup in self.lineups for agent in lineup.agents.values())

    def checkpoint(self) -> None:
        """Checkpoint every folder after the episodes done."""
        assert self.group is not None
        self.group.sync()
        for folder, lineup in zip(self.folders, self.lineups, strict=True):
            folder.checkpoint(lineup, self.threads, self.kept_checkpoints)

    def checkpoint_due(self) -> bool:
        """Whether the schedule asks for a checkpoint after the episodes done
        (``checkpoint_every``, ``training.keep_checkpoints``)."""
        return due(self.episodes_done, self.checkpoint_every, self.kept_checkpoints)

    def run(self, episodes: int) -> Path:
        """Play and record ``episodes`` more episodes, checkpointing on the schedule and after
        the last one.

        Raises:
            RunInterrupted: on SIGINT / SIGTERM. The first signal lets the episode in flight
                finish, then checkpoints; a second one stops at once (the episode in flight
                is lost, and ``--resume`` continues from the newest checkpoint).
        """
        if self.trainer is None:
            self.prepare()
        assert self.trainer is not None
        start = self.episodes_done
        bar = Progress(self.scenario, len(self.folders), start, start + episodes, self.progress)
        stop = StopRequests(self.handle_signals, notice=bar.notice)
        observers = [_Record(self.folders), bar, _Checkpoints(self, stop)]
        try:
            with stop:
                if train(self.trainer, range(start, start + episodes), observers, stop):
                    raise RunInterrupted(self.out_dir, self.episodes_done, self.last_checkpoint)
        except RunInterrupted:
            raise
        except KeyboardInterrupt:
            raise RunInterrupted(self.out_dir, self.episodes_done, self.last_checkpoint) from None
        finally:
            bar.close()
        return self.out_dir


class _Record(Observer):
    """Each lineup's episode into its run folder."""

    def __init__(self, folders: list[RunFolder]) -> None:
        self.folders = folders

    def episode_done(self, results: list[EpisodeResult]) -> None:
        for folder, result in zip(self.folders, results, strict=True):
            folder.record(result)


class _Checkpoints(Observer):
    """A checkpoint when the schedule or a stop request asks for one, and at the end."""

    def __init__(self, runner: Runner, stop: StopRequests) -> None:
        self.runner = runner
        self.stop = stop

    def episode_done(self, results: list[EpisodeResult]) -> None:
        if self.stop.requested or self.runner.checkpoint_due():
            self.runner.checkpoint()

    def run_done(self) -> None:
        if self.runner.last_checkpoint != self.runner.episodes_done:
            self.runner.checkpoint()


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


def check_seeds_dir(path: Path) -> None:
    """Refuse a folder that already holds a run over seeds, or a run."""
    if (path / SEEDS_FILE).exists():
        raise RunDirError(
            f"{path} already holds a run over seeds ({SEEDS_FILE}); choose another output "
            "folder, nothing was changed"
        )
    check_run_dir(path)
