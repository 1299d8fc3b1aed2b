"""Runs over several seeds: one run folder per seed, the learners trained as populations.

``marketsim run SCENARIO --seeds 0-4 --out DIR`` writes::

    DIR/seeds.json      the seeds and the scenario's name (written first; marks the folder)
    DIR/seed-0/ ...     one ordinary run folder per seed (``marketsim.lab.runner``), the
                        scenario with ``seed: k``: resumable, evaluable and reported on its own
    DIR/report.md       per-seed results, the mean over seeds with its 95% interval, the count
    DIR/curves.png      of seeds above always-accept, and the learning curves over seeds

The seeds are one ``Runner`` with a lineup per seed: every seed's day is played in lockstep
with the others' (``engine.play_day`` over the group), each learning platform's learners of all
the seeds acting and learning as one ``agents.population.Population`` (one batched
computation), the other platforms on their own. A seed's run is thus the run ``marketsim run
SCENARIO --seed k`` makes, except that its learner's arithmetic is batched with the other
seeds' (equal up to float rounding).

Checkpoints are each seed's own (``checkpoints/`` in its folder), written for all seeds at the
same episodes; ``resume_seeds`` continues every seed from the newest checkpoint they all hold
(two are kept, so a kill while the seeds' checkpoints were being written loses at most the
newest), and a resumed population equals the uninterrupted one bit for bit. Signals as in a
single run: the first SIGINT / SIGTERM finishes the day in flight and checkpoints every seed.
(The seeds themselves, ``episode_seed`` and ``agent_seed``, are derived in
``marketsim.lab.scenario``.)
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator, Sequence
from pathlib import Path

from marketsim.files import folder_lock
from marketsim.lab.checkpoints import intact, list_checkpoints
from marketsim.lab.evaluation import evaluate_run
from marketsim.lab.reports.over_seeds import write_seeds_report
from marketsim.lab.rundir import CONFIG_FILE, ResumeError, read_seeds, seed_dir, write_config
from marketsim.lab.runner import Runner, check_seeds_dir
from marketsim.lab.runs import (
    conclude,
    default_run_dir,
    evaluated_checkpoint,
    play,
    warn,
    with_overrides,
)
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
    if not seeds:
        raise ValueError("a run over seeds needs at least one seed")
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scenario = with_overrides(scenario, episodes=episodes, seed=None, every=checkpoint_every)
    out = Path(out_dir) if out_dir is not None else default_run_dir(scenario)
    with _locked(out, seeds):
        check_seeds_dir(out)
        runner = Runner(scenario, out, seeds=seeds, progress=progress, threads=threads)
        with contextlib.closing(runner):  # the agents' processes end with the training
            runner.prepare()
            play(runner, scenario.training.episodes, report=report)
        conclude(runner, report=report, evaluate=evaluate)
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
        if other.seed != seed or other.with_(seed=first.seed) != first:
            raise ResumeError(
                f"{seed_dir(out, seed) / CONFIG_FILE}: not the scenario of the other seeds "
                f"with seed {seed}"
            )
    held = [_intact_checkpoints(seed_dir(out, s)) for s in seeds]
    common = set.intersection(*(set(h) for h in held))
    if not common:
        raise ResumeError(
            f"no checkpoint common to every seed in {out} to resume from (the run stopped "
            "before its first one); start it again in a new folder"
        )
    at = max(common)
    scenario = with_overrides(first, episodes=episodes, seed=None, every=checkpoint_every)
    total = scenario.training.episodes
    if total < at:
        raise ResumeError(
            f"--episodes {total}: the seeds already have {at} checkpointed episode(s); give at "
            "least that many"
        )
    wants_evaluation = evaluate and bool(scenario.learners) and scenario.evaluation.episodes > 0
    evaluated = all(evaluated_checkpoint(seed_dir(out, s)) == at for s in seeds)
    if total == at and (evaluated or not wants_evaluation):
        if report and not (out / REPORT_FILE).exists():
            write_seeds_report(out)
        return SeedsOutcome(out, seeds, at, total, 0, was_complete=True)
    runner = Runner(scenario, out, seeds=seeds, progress=progress, threads=threads)
    for folder in runner.folders:
        if folder.scenario != load_scenario(folder.run_dir / CONFIG_FILE):
            write_config(folder.run_dir, folder.scenario)
    with contextlib.closing(runner):
        runner.restore([h[at] for h in held])
        play(runner, total - at, report=report)
    conclude(runner, report=report, evaluate=evaluate)
    return SeedsOutcome(out, seeds, at, total, total - at)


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


def _intact_checkpoints(run_dir: Path) -> dict:
    """A seed's intact checkpoints by episodes; each damaged one is reported and left out."""
    held = {}
    for found in list_checkpoints(run_dir):
        problem = intact(found)
        if problem is None:
            held[found.episodes] = found
        else:
            warn(f"skipping the damaged checkpoint {run_dir.name}/{found.path.name}: {problem}")
    return held
