"""The run verbs on any run folder: ``start`` (``marketsim run``), ``resume`` (``marketsim run
--resume``) and ``evaluate`` (``marketsim evaluate``), each taking a single run's folder or a
seeds folder (``marketsim run --seeds``). This is the one place that tells the two apart
(``rundir.is_seeds_dir``); the CLI calls these and does not.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from marketsim.lab.evaluation import evaluate_run
from marketsim.lab.rundir import ResumeError, is_seeds_dir
from marketsim.lab.runner import check_run_dir, check_seeds_dir
from marketsim.lab.runs import ResumeOutcome, resume_run, run_scenario
from marketsim.lab.scenario import Scenario
from marketsim.lab.seed_runs import SeedsOutcome, evaluate_seeds, resume_seeds, run_seeds


def check_out_dir(path: Path, seeds: Sequence[int] | None) -> None:
    """Refuse an output folder that already holds a run (``runner.RunDirError``)."""
    (check_run_dir if seeds is None else check_seeds_dir)(path)


def start(
    scenario: Scenario,
    *,
    seeds: Sequence[int] | None = None,
    seed: int | None = None,
    **options: object,
) -> Path:
    """A new run (``runs.run_scenario``), or one over ``seeds`` (``seed_runs.run_seeds``);
    ``options`` are theirs. Returns the run or seeds folder."""
    if seeds is not None:
        return run_seeds(scenario, seeds, **options).out_dir  # type: ignore[arg-type]
    return run_scenario(scenario, seed=seed, **options)  # type: ignore[arg-type]


def resume(
    out: Path,
    *,
    scenario: str | Path | None = None,
    seeds: Sequence[int] | None = None,
    seed: int | None = None,
    **options: object,
) -> ResumeOutcome | SeedsOutcome:
    """Continue the run in ``out``: a single run (``runs.resume_run``, which checks
    ``scenario`` and ``seed`` against its record) or a run over seeds
    (``seed_runs.resume_seeds``, whose seeds and scenario are recorded).

    Raises:
        ResumeError: as those, and flags that do not fit the folder's kind.
    """
    if is_seeds_dir(out):
        if scenario is not None or seeds is not None or seed is not None:
            raise ResumeError(
                f"{out} is a run over seeds: resume it with --out DIR --resume alone "
                "(its seeds and scenario are recorded)"
            )
        return resume_seeds(out, **options)  # type: ignore[arg-type]
    if seeds is not None:
        raise ResumeError(f"{out} is a single run, not a run over seeds: drop --seeds to resume it")
    return resume_run(out, scenario=scenario, seed=seed, **options)  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class Evaluated:
    """What ``evaluate`` wrote.

    Attributes:
        evaluation: the run's ``evaluation.csv`` (None for a seeds folder: one per seed).
        report: the rewritten report (the report over seeds for a seeds folder).
    """

    evaluation: Path | None
    report: Path


def evaluate(
    out: Path,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    progress: bool = True,
    threads: int | None = None,
) -> Evaluated:
    """Evaluate the newest checkpoint of the run in ``out`` (of every seed's run in a seeds
    folder) and rewrite the report.

    Raises:
        EvaluationError, ResumeError, ValueError: not a run, no checkpoint, a bad value, or
            ``seed`` given for a seeds folder.
    """
    from marketsim.lab.reports.run import write_report  # matplotlib: only when a report is written

    if is_seeds_dir(out):
        if seed is not None:
            raise ResumeError(
                "--seed does not apply to a run over seeds: each seed evaluates on its own days"
            )
        report = evaluate_seeds(out, episodes=episodes, progress=progress, threads=threads)
        return Evaluated(None, report)
    path = evaluate_run(out, episodes=episodes, seed=seed, progress=progress, threads=threads)
    return Evaluated(path, write_report(out))
