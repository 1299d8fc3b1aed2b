"""Runs over several seeds: one run folder per seed, the learners trained as populations.

``marketsim run SCENARIO --seeds 0-4 --out DIR`` writes::

    DIR/seeds.json      the seeds and the scenario's name (written first; marks the folder)
    DIR/seed-0/ ...     one ordinary run folder per seed (``marketsim.lab.runner``), the
                        scenario with ``seed: k``: resumable, evaluable and reported on its own
    DIR/report.md       per-seed results, the mean over seeds with its 95% interval, the count
    DIR/curves.png      of seeds above always-accept, and the learning curves over seeds

Every seed's day is played in lockstep with the others' (``Runner.begin_day``, ``step_day``,
``end_day``): per interval, each learning platform's learners of all the seeds act and learn
as one ``agents.population.Population`` (one batched computation), the other platforms act
on their own. A seed's run is thus the run ``marketsim run SCENARIO --seed k`` makes, except
that its learner's arithmetic is batched with the other seeds' (equal up to float rounding).

Checkpoints are each seed's own (``checkpoints/`` in its folder), written for all seeds at the
same episodes; ``resume_seeds`` continues every seed from the newest checkpoint they all hold
(two are kept, so a kill while the seeds' checkpoints were being written loses at most the
newest), and a resumed population equals the uninterrupted one bit for bit. Signals as in a
single run: the first SIGINT / SIGTERM finishes the day in flight and checkpoints every seed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import statistics
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from marketsim.files import folder_lock, write_text_atomic
from marketsim.lab.checkpoints import intact, list_checkpoints
from marketsim.lab.evaluation import evaluate_run
from marketsim.lab.reports.over_seeds import write_seeds_report
from marketsim.lab.rundir import (
    CONFIG_FILE,
    SEEDS_FILE,
    SEEDS_VERSION,
    ResumeError,
    read_seeds,
    seed_dir,
    write_config,
)
from marketsim.lab.runner import (
    RunDirError,
    RunInterrupted,
    Runner,
    StopRequests,
    check_run_dir,
)
from marketsim.lab.runs import default_run_dir, evaluated_checkpoint, warn, with_overrides
from marketsim.lab.scenario import Scenario, load_scenario

REPORT_FILE = "report.md"  # the report over seeds (marketsim.lab.reports.over_seeds)


@dataclasses.dataclass(frozen=True)
class SeedsOutcome:
    """What ``run_seeds`` or ``resume_seeds`` did.

    Attributes:
        out_dir: the seeds folder.
        seeds: its seeds.
        resumed_from: episodes of the checkpoint every seed continued from (0: a new run).
        episodes: episodes each seed's run now has.
        played: episodes played by this call, per seed.
        was_complete: nothing was left to play or evaluate.
    """

    out_dir: Path
    seeds: list[int]
    resumed_from: int
    episodes: int
    played: int
    was_complete: bool = False


class _Solo:
    """Learners of one platform that cannot form a population, each acting on its own,
    behind the population's interface."""

    def __init__(self, members: Sequence[Any]) -> None:
        self.members = list(members)

    def act(self, observations: Sequence[np.ndarray], explore: bool = False) -> list[np.ndarray]:
        return [m.act(o, explore=explore) for m, o in zip(self.members, observations, strict=True)]

    def observe(self, transitions: Sequence[dict[str, Any]]) -> list[dict[str, float]]:
        return [m.observe(**t) for m, t in zip(self.members, transitions, strict=True)]

    def sync_members(self) -> None:
        pass


def _group(members: Sequence[Any]) -> Any:
    """A population of ``members`` if they are learners of one batched kind, else ``_Solo``."""
    from agents.ddpg import DDPG  # torch: only once a run has learners
    from agents.population import Population

    if all(isinstance(m, DDPG) for m in members):
        return Population(members)
    return _Solo(members)


class SeedRuns:
    """The seeds' runners, played in lockstep with one population per learning platform.

    Args:
        scenario: the scenario (its own seed is replaced by each seed).
        seeds: the seeds, at least one.
        out_dir: the seeds folder.
        progress: show one progress bar over the episodes.
        threads: torch threads (default: ``rollout.DEFAULT_THREADS``, or the checkpoints').
        checkpoint_every: episodes between checkpoints (default: the scenario's).
    """

    def __init__(
        self,
        scenario: Scenario,
        seeds: Sequence[int],
        out_dir: str | Path,
        *,
        progress: bool = True,
        threads: int | None = None,
        checkpoint_every: int | None = None,
    ) -> None:
        if not seeds:
            raise ValueError("a run over seeds needs at least one seed")
        self.scenario = scenario
        self.seeds = list(seeds)
        self.out_dir = Path(out_dir)
        self.progress = progress
        self.runners = [
            Runner(
                scenario.model_copy(update={"seed": seed}),
                seed_dir(out_dir, seed),
                progress=False,
                threads=threads,
                checkpoint_every=checkpoint_every,
                handle_signals=False,  # the seeds' loop handles them, once for all
            )
            for seed in self.seeds
        ]
        self.groups: dict[str, Any] = {}

    @property
    def episodes_done(self) -> int:
        return self.runners[0].episodes_done

    def prepare(self) -> None:
        """Create the seeds folder, every seed's run folder, env and agents."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        data = {"version": SEEDS_VERSION, "seeds": self.seeds, "scenario": self.scenario.name}
        write_text_atomic(self.out_dir / SEEDS_FILE, json.dumps(data, indent=2) + "\n")
        for runner in self.runners:
            runner.prepare()
        self._group()

    def restore(self, episodes: int) -> None:
        """Every seed from its checkpoint after ``episodes`` episodes."""
        for runner in self.runners:
            found = {c.episodes: c for c in list_checkpoints(runner.run_dir)}
            runner.restore(found[episodes])
        self._group()

    def _group(self) -> None:
        for p in self.scenario.learners:
            self.groups[p] = _group([runner.agents[p] for runner in self.runners])

    def play_episode(self, episode: int) -> list[float]:
        """Play episode ``episode`` on every seed, in lockstep, and record it; returns the
        focal platform's revenue per seed."""
        runners = self.runners
        days = [runner.begin_day(episode) for runner in runners]
        while days[0].live:
            if any(day.live != days[0].live for day in days):
                raise RuntimeError(f"the seeds' days fell out of step in episode {episode}")
            given: list[dict[str, np.ndarray]] = [{} for _ in runners]
            for p, group in self.groups.items():
                if p in days[0].live:
                    actions = group.act([day.obs[p] for day in days], explore=True)
                    for chosen, action in zip(given, actions, strict=True):
                        chosen[p] = action
            moves = [
                runner.step_day(day, runner.day_actions(day, chosen))
                for runner, day, chosen in zip(runners, days, given, strict=True)
            ]
            for p, group in self.groups.items():
                if p in moves[0]:
                    stats = group.observe([move[p] for move in moves])
                    for day, member_stats in zip(days, stats, strict=True):
                        day.log.add_stats(p, member_stats)
        revenues = []
        for runner, day in zip(runners, days, strict=True):
            result = runner.end_day(day)
            runner.record(result)
            focal = self.scenario.focal
            revenues.append(next(r["revenue"] for r in result.rows if r["platform"] == focal))
        return revenues

    def checkpoint(self) -> None:
        for group in self.groups.values():
            group.sync_members()
        for runner in self.runners:
            runner.checkpoint()

    @property
    def last_checkpoint(self) -> int | None:
        return self.runners[-1].last_checkpoint  # the last seed's is written last

    def run(self, episodes: int) -> None:
        """Play ``episodes`` more episodes on every seed, checkpointing as a run does.

        Raises:
            RunInterrupted: on SIGINT / SIGTERM (``run_dir`` is the seeds folder).
        """
        start = self.episodes_done
        focal = self.scenario.focal
        bar = tqdm(
            total=start + episodes,
            initial=start,
            desc=f"{self.scenario.name} x {len(self.seeds)} seeds",
            unit="episode",
            disable=not self.progress,
            dynamic_ncols=True,
        )
        stop = StopRequests(True, notice=lambda m: tqdm.write(m, file=sys.stderr))
        try:
            with stop:
                for episode in range(start, start + episodes):
                    revenue = statistics.fmean(self.play_episode(episode))
                    bar.set_postfix_str(f"{focal} revenue {revenue:.1f} (mean over seeds)")
                    bar.update()
                    if stop.requested or self.runners[0].checkpoint_due():
                        self.checkpoint()
                    if stop.requested:
                        raise RunInterrupted(self.out_dir, self.episodes_done, self.last_checkpoint)
                if self.last_checkpoint != self.episodes_done:
                    self.checkpoint()  # the end of the run
                if stop.requested:
                    raise RunInterrupted(self.out_dir, self.episodes_done, self.last_checkpoint)
        except RunInterrupted:
            raise
        except KeyboardInterrupt:
            raise RunInterrupted(self.out_dir, self.episodes_done, self.last_checkpoint) from None
        finally:
            bar.close()


def run_seeds(
    scenario: Scenario | str | Path,
    seeds: Sequence[int],
    *,
    episodes: int | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    report: bool = True,
    checkpoint_every: int | None = None,
    threads: int | None = None,
    evaluate: bool = True,
) -> SeedsOutcome:
    """Run a scenario on every seed of ``seeds``, its learners trained as populations.

    Arguments as ``runs.run_scenario``. Returns the outcome; the seeds folder holds one run
    folder per seed and ``report.md``.

    Raises:
        ScenarioError, RunDirError, RunInterrupted: as ``run_scenario``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scenario = with_overrides(scenario, episodes=episodes, seed=None, every=checkpoint_every)
    out = Path(out_dir) if out_dir is not None else default_run_dir(scenario)
    with _locked(out, seeds):
        check_seeds_dir(out)
        runs = SeedRuns(scenario, seeds, out, progress=progress, threads=threads)
        runs.prepare()
        _play(runs, scenario.training.episodes, report=report)
        _conclude(runs, report=report, evaluate=evaluate)
    return SeedsOutcome(out, list(seeds), 0, scenario.training.episodes, scenario.training.episodes)


def resume_seeds(
    out_dir: str | Path,
    *,
    episodes: int | None = None,
    checkpoint_every: int | None = None,
    threads: int | None = None,
    progress: bool = True,
    report: bool = True,
    evaluate: bool = True,
) -> SeedsOutcome:
    """Continue every seed of a seeds folder from the newest checkpoint they all hold.

    Raises:
        ResumeError: not a seeds folder, a seed without its run, no common checkpoint, the
            seeds' scenarios differing in more than the seed, or a budget below what is done.
        RunInterrupted: on SIGINT / SIGTERM.
    """
    out = Path(out_dir)
    seeds = read_seeds(out)
    with _locked(out, seeds):
        return _resume_locked(
            out, seeds, episodes, checkpoint_every, threads, progress, report, evaluate
        )


@contextlib.contextmanager
def _locked(out: Path, seeds: Sequence[int]) -> Iterator[None]:
    """The seeds folder and every seed's run folder, locked (``files.folder_lock``)."""
    with contextlib.ExitStack() as stack:
        stack.enter_context(folder_lock(out))
        for seed in seeds:
            stack.enter_context(folder_lock(seed_dir(out, seed)))
        yield


def _resume_locked(
    out: Path,
    seeds: list[int],
    episodes: int | None,
    checkpoint_every: int | None,
    threads: int | None,
    progress: bool,
    report: bool,
    evaluate: bool,
) -> SeedsOutcome:
    scenarios = []
    for seed in seeds:
        config = seed_dir(out, seed) / CONFIG_FILE
        if not config.is_file():
            raise ResumeError(f"{seed_dir(out, seed)} holds no run to resume (no {CONFIG_FILE})")
        scenarios.append(load_scenario(config))
    first = scenarios[0]
    for seed, other in zip(seeds, scenarios, strict=True):
        if other.seed != seed or other.model_copy(update={"seed": first.seed}) != first:
            raise ResumeError(
                f"{seed_dir(out, seed) / CONFIG_FILE}: not the scenario of the other seeds "
                f"with seed {seed}"
            )
    held = [_intact_episodes(seed_dir(out, s)) for s in seeds]
    common = set.intersection(*held)
    if not common:
        raise ResumeError(
            f"no checkpoint common to every seed in {out} to resume from (the run stopped "
            "before its first one); start it again in a new folder"
        )
    at = max(common)
    total = first.training.episodes if episodes is None else episodes
    if isinstance(total, bool) or not isinstance(total, int) or total < at:
        raise ResumeError(
            f"--episodes {total}: the seeds already have {at} checkpointed episode(s); give at "
            "least that many"
        )
    scenario = with_overrides(first, episodes=total, seed=None, every=checkpoint_every)
    wants_evaluation = evaluate and bool(scenario.learners) and scenario.evaluation.episodes > 0
    evaluated = all(evaluated_checkpoint(seed_dir(out, s)) == at for s in seeds)
    if total == at and (evaluated or not wants_evaluation):
        if report and not (out / REPORT_FILE).exists():
            write_seeds_report(out)
        return SeedsOutcome(out, seeds, at, total, 0, was_complete=True)
    runs = SeedRuns(scenario, seeds, out, progress=progress, threads=threads)
    for runner in runs.runners:
        if runner.scenario != load_scenario(runner.run_dir / CONFIG_FILE):
            write_config(runner.run_dir, runner.scenario)
    runs.restore(at)
    _play(runs, total - at, report=report)
    _conclude(runs, report=report, evaluate=evaluate)
    return SeedsOutcome(out, seeds, at, total, total - at)


def check_seeds_dir(path: Path) -> None:
    """Refuse a folder that already holds a run over seeds, or a run."""
    if (path / SEEDS_FILE).exists():
        raise RunDirError(
            f"{path} already holds a run over seeds ({SEEDS_FILE}); choose another output "
            "folder, nothing was changed"
        )
    check_run_dir(path)


def _play(runs: SeedRuns, episodes: int, *, report: bool) -> None:
    try:
        runs.run(episodes)
    except RunInterrupted:
        if report and runs.episodes_done:
            _reports(runs)
        raise


def _conclude(runs: SeedRuns, *, report: bool, evaluate: bool) -> None:
    """Each seed's greedy evaluation (learning runs), then the seeds' reports."""
    scenario = runs.scenario
    if evaluate and scenario.learners and scenario.evaluation.episodes > 0:
        for runner in runs.runners:
            if evaluated_checkpoint(runner.run_dir) == runner.last_checkpoint:
                continue
            try:
                evaluate_run(
                    runner.run_dir, episodes=scenario.evaluation.episodes, progress=runs.progress
                )
            except KeyboardInterrupt:
                if report:
                    _reports(runs)
                raise RunInterrupted(
                    runs.out_dir, runs.episodes_done, runs.last_checkpoint, "evaluation"
                ) from None
    if report:
        _reports(runs)


def _reports(runs: SeedRuns) -> None:
    from marketsim.lab.reports.run import write_report  # matplotlib: only when a report is written

    for runner in runs.runners:
        if runner.episodes_done:
            write_report(runner.run_dir)
    write_seeds_report(runs.out_dir)


def evaluate_seeds(
    out_dir: str | Path,
    *,
    episodes: int | None = None,
    progress: bool = True,
    threads: int | None = None,
) -> Path:
    """``marketsim evaluate`` on a seeds folder: every seed's run, then the seeds' report.

    Returns:
        The path of the seeds' ``report.md``.
    """
    from marketsim.lab.reports.run import write_report  # matplotlib: only when a report is written

    out = Path(out_dir)
    for seed in read_seeds(out):
        evaluate_run(seed_dir(out, seed), episodes=episodes, progress=progress, threads=threads)
        write_report(seed_dir(out, seed))
    return write_seeds_report(out)


def _intact_episodes(run_dir: Path) -> set[int]:
    """The episodes of a seed's intact checkpoints; each damaged one is reported and left out."""
    held = set()
    for found in list_checkpoints(run_dir):
        problem = intact(found)
        if problem is None:
            held.add(found.episodes)
        else:
            warn(f"skipping the damaged checkpoint {run_dir.name}/{found.path.name}: {problem}")
    return held
