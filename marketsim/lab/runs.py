"""Start a run, or resume one: the verbs behind ``marketsim run`` and ``marketsim run
--resume``, each a ``marketsim.lab.runner.Runner`` (one lineup, or one per seed, through the
one day loop of ``marketsim.lab.engine``) driven through its episodes, then the greedy
evaluation and the reports.

``run_scenario`` plays a scenario into a new run folder; ``resume_run`` continues one from its
newest intact checkpoint (a damaged one is skipped with a warning, ``docs/training.md``), so
its results equal an uninterrupted run's. ``play`` and ``conclude`` (the training, then the
evaluations and reports) are those of every run, over seeds too (``marketsim.lab.seed_runs``);
``marketsim.lab.verbs`` is the one place that tells a run folder from a seeds folder.
"""

from __future__ import annotations

import dataclasses
import sys
from contextlib import closing
from datetime import datetime
from pathlib import Path
from typing import Any

from marketsim.files import folder_lock
from marketsim.lab.checkpoints import CHECKPOINTS_DIR, list_checkpoints, newest_intact_checkpoint
from marketsim.lab.configfile import differences
from marketsim.lab.evaluation import evaluate_run, read_evaluation
from marketsim.lab.reports.over_seeds import write_seeds_report
from marketsim.lab.rundir import CONFIG_FILE, REPORT_FILE, ResumeError, write_config
from marketsim.lab.runner import Runner
from marketsim.lab.scenario import Scenario, load_scenario
from marketsim.lab.signals import RunInterrupted


@dataclasses.dataclass(frozen=True)
class ResumeOutcome:
    """What ``resume_run`` did.

    Attributes:
        run_dir: the run folder.
        resumed_from: episodes of the checkpoint it continued from.
        episodes: episodes the run now has (its total budget).
        played: episodes played by this call (0 if it only evaluated or found it complete).
        evaluated: whether this call ran the greedy evaluation.
        was_complete: the run had its whole budget and evaluation before this call.
    """

    run_dir: Path
    resumed_from: int
    episodes: int
    played: int
    evaluated: bool
    was_complete: bool


def run_scenario(
    scenario: Scenario | str | Path,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    report: bool = True,
    checkpoint_every: int | None = None,
    threads: int | None = None,
    evaluate: bool = True,
) -> Path:
    """Play a scenario and write its run folder.

    Args:
        scenario: a ``Scenario`` or the path of a scenario file.
        episodes: episodes to play (default: ``training.episodes``); recorded in config.yaml.
        seed: root seed replacing the scenario's; recorded in config.yaml.
        out_dir: the run folder; default ``<output.dir>/<name>/<YYYYmmdd-HHMMSS>``.
        progress: show a progress bar.
        report: write ``report.md`` and its figures at the end.
        checkpoint_every: episodes between checkpoints, replacing ``training.checkpoint_every``
            (recorded in config.yaml).
        threads: torch threads (default: ``DEFAULT_THREADS``).
        evaluate: after training, run the greedy evaluation (``evaluation.episodes`` days) if
            the scenario has learning platforms.

    Returns:
        The run folder.

    Raises:
        ScenarioError: invalid scenario.
        RunDirError: ``out_dir`` already holds a run (nothing in it is touched).
        RunInterrupted: SIGINT / SIGTERM; finished episodes are written and checkpointed, and
            reported if ``report``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scenario = with_overrides(scenario, episodes=episodes, seed=seed, every=checkpoint_every)
    run_dir = Path(out_dir) if out_dir is not None else default_run_dir(scenario)

    with folder_lock(run_dir):  # a second process on the same folder stops at once
        runner = Runner(scenario, run_dir, progress=progress, threads=threads)
        with closing(runner):  # the agents' processes end with the training
            runner.prepare()
            play(runner, scenario.training.episodes, report=report)
        conclude(runner, report=report, evaluate=evaluate)
    return run_dir


def resume_run(
    run_dir: str | Path,
    *,
    scenario: Scenario | str | Path | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    checkpoint_every: int | None = None,
    threads: int | None = None,
    progress: bool = True,
    report: bool = True,
    evaluate: bool = True,
) -> ResumeOutcome:
    """Continue a run from the newest complete checkpoint in its folder.

    The run's scenario is ``run_dir/config.yaml``. A ``scenario`` given as well must equal it
    except for ``training.episodes``, ``training.checkpoint_every`` and ``output`` (the seed
    compared is ``seed`` if given); ``seed`` alone must equal the recorded one. Rows of
    ``metrics.csv`` and action logs written after the checkpoint are replaced, so the result
    equals an uninterrupted run's.

    Args:
        run_dir: the run folder.
        scenario: the scenario the run was started with, to check (optional).
        episodes: the run's total budget (default: the recorded ``training.episodes``);
            larger than the recorded one extends the run.
        seed: the root seed, to check.
        checkpoint_every: replaces ``training.checkpoint_every`` (recorded in config.yaml).
        threads: torch threads (default: the checkpoint's).
        progress: show a progress bar.
        report: rewrite ``report.md`` at the end.
        evaluate: run the greedy evaluation after training if the run has learners.

    Raises:
        ResumeError: no run or no checkpoint in ``run_dir``, a different scenario or seed,
            or a budget below the episodes already checkpointed.
        RunInterrupted: SIGINT / SIGTERM, as in ``run_scenario``.
    """
    run_dir = Path(run_dir)
    config = run_dir / CONFIG_FILE
    if not config.is_file():
        raise ResumeError(f"{run_dir} holds no run to resume (no {CONFIG_FILE})")
    with folder_lock(run_dir):  # a second process on the same folder stops at once
        return _resume_locked(
            run_dir,
            scenario=scenario,
            episodes=episodes,
            seed=seed,
            checkpoint_every=checkpoint_every,
            threads=threads,
            progress=progress,
            report=report,
            evaluate=evaluate,
        )


def _resume_locked(
    run_dir: Path,
    *,
    scenario: Scenario | str | Path | None,
    episodes: int | None,
    seed: int | None,
    checkpoint_every: int | None,
    threads: int | None,
    progress: bool,
    report: bool,
    evaluate: bool,
) -> ResumeOutcome:
    config = run_dir / CONFIG_FILE
    recorded = load_scenario(config)
    if scenario is not None:
        given = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if seed is not None:
            given = given.with_(seed=seed)
        differences = scenario_differences(recorded, given)
        if differences:
            where, mine, theirs = differences[0]
            others = [path for path, _, _ in differences[1:]]
            more = f" (also {', '.join(others[:3])}{', ...' if len(others) > 3 else ''})"
            more = more if others else ""
            raise ResumeError(
                f"the scenario differs from {config} at {where}: {theirs!r} given, "
                f"{mine!r} recorded{more}; --resume continues the recorded run "
                f"(pass {config} or omit SCENARIO)"
            )
    elif seed is not None and seed != recorded.seed:
        raise ResumeError(f"--seed {seed} differs from the run's seed {recorded.seed} ({config})")
    checkpoint = newest_intact_checkpoint(run_dir, warn=warn)
    if checkpoint is None:
        damaged = " intact" if list_checkpoints(run_dir) else ""
        raise ResumeError(
            f"no{damaged} checkpoint in {run_dir / CHECKPOINTS_DIR} to resume from "
            "(the run stopped before its first one); start it again in a new folder"
        )
    scenario = with_overrides(recorded, episodes=episodes, seed=None, every=checkpoint_every)
    total = scenario.training.episodes
    if total < checkpoint.episodes:
        raise ResumeError(
            f"--episodes {total}: the run already has {checkpoint.episodes} checkpointed "
            "episode(s); give at least that many"
        )
    wants_evaluation = evaluate and bool(scenario.learners) and scenario.evaluation.episodes > 0
    evaluated = evaluated_checkpoint(run_dir) == checkpoint.episodes
    if total == checkpoint.episodes and (evaluated or not wants_evaluation):
        if report and not (run_dir / REPORT_FILE).exists():
            _report(run_dir)
        return ResumeOutcome(run_dir, checkpoint.episodes, total, 0, False, True)
    if scenario != recorded:
        write_config(run_dir, scenario)

    runner = Runner(scenario, run_dir, progress=progress, threads=threads)
    with closing(runner):
        runner.restore([checkpoint])
        play(runner, total - checkpoint.episodes, report=report)
    did_evaluate = conclude(runner, report=report, evaluate=evaluate)
    return ResumeOutcome(
        run_dir, checkpoint.episodes, total, total - checkpoint.episodes, did_evaluate, False
    )


def warn(message: str) -> None:
    """A one-line warning on stderr (``marketsim: warning: ...``)."""
    print(f"marketsim: warning: {message}", file=sys.stderr, flush=True)


def with_overrides(
    scenario: Scenario, *, episodes: int | None, seed: int | None, every: int | None
) -> Scenario:
    """``scenario`` with the command line's overrides (None: unchanged), each checked by the
    scenario's model as the file is (``Scenario.with_``; a bad one is a ``ScenarioError``)."""
    changes = {"training.episodes": episodes, "training.checkpoint_every": every, "seed": seed}
    return scenario.with_({key: value for key, value in changes.items() if value is not None})


def play(runner: Runner, episodes: int, *, report: bool) -> None:
    """``runner.run(episodes)``; on an interruption, the reports of what was played."""
    try:
        runner.run(episodes)
    except RunInterrupted:
        if report and runner.episodes_done:
            write_reports(runner)
        raise


def conclude(runner: Runner, *, report: bool, evaluate: bool) -> bool:
    """The end of a run: each run folder's greedy evaluation (learning runs; one already
    made of the newest checkpoint is kept), then the reports.

    Returns:
        Whether an evaluation ran.
    """
    scenario = runner.scenario
    days = scenario.evaluation.episodes
    evaluated = False
    if evaluate and scenario.learners and days > 0:
        for run_dir in runner.run_dirs:
            if evaluated_checkpoint(run_dir) == runner.last_checkpoint:
                continue
            try:
                # From the checkpoint just written, into fresh agents: the training lineup's
                # state (e.g. a learner's statistics) is left as it is.
                evaluate_run(run_dir, episodes=days, progress=runner.progress)
            except KeyboardInterrupt:
                if report:
                    write_reports(runner)
                raise RunInterrupted(
                    runner.out_dir, runner.episodes_done, runner.last_checkpoint, "evaluation"
                ) from None
            evaluated = True
    if report:
        write_reports(runner)
    return evaluated


def write_reports(runner: Runner) -> None:
    """The run's report; over seeds, each seed's (of those with an episode) and the seeds'."""
    for run_dir, folder in zip(runner.run_dirs, runner.folders, strict=True):
        if folder.episodes_done or runner.seeds is None:
            _report(run_dir)
    if runner.seeds is not None:
        write_seeds_report(runner.out_dir)


def scenario_differences(a: Scenario, b: Scenario) -> list[tuple[str, Any, Any]]:
    """Fields where two scenarios differ, as (dotted path, value in a, value in b), ignoring
    what does not change a run's results: ``training.episodes`` (the budget),
    ``training.checkpoint_every`` and ``output``."""
    ignored = {"training.episodes", "training.checkpoint_every", "output"}
    return differences(a.to_dict(), b.to_dict(), ignored)


def evaluated_checkpoint(run_dir: str | Path) -> int | None:
    """Episodes of the checkpoint ``evaluation.csv`` evaluated, or None if there is none
    (or it cannot be read: the run is then evaluated again)."""
    try:
        evaluation = read_evaluation(run_dir)
        return None if evaluation.empty else int(evaluation["checkpoint_episodes"].iloc[0])
    except (KeyError, TypeError, ValueError):  # pandas' parser errors are ValueErrors
        return None


def default_run_dir(scenario: Scenario, now: datetime | None = None) -> Path:
    """``<output.dir>/<name>/<YYYYmmdd-HHMMSS>``, with ``-2``, ``-3``... if that exists."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(scenario.output.dir) / scenario.name / stamp
    candidate, k = base, 1
    while candidate.exists():
        k += 1
        candidate = base.with_name(f"{stamp}-{k}")
    return candidate


def _report(run_dir: Path) -> None:
    from marketsim.lab.reports.run import write_report  # matplotlib: only when a report is written

    write_report(run_dir)
