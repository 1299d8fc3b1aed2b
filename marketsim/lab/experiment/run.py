"""Running an experiment: every variant trained on the budget's seeds, resumably, side by side.

``run_experiment(experiment, budget, out)`` writes::

    OUT/experiment.json   what is being run (variants' scenarios, budget): written first;
                          a rerun with the same content resumes, another is refused
    OUT/scenarios/<v>.yaml   each variant's resolved scenario, with the budget's episodes
    OUT/runs/<v>/         each variant's run over seeds (``marketsim run --seeds``: one run
                          folder per seed, learners batched as populations, its own report)
    OUT/logs/<v>.log      what that run printed
    OUT/results.csv       the focal platform's training days: one row per variant, seed, day
    OUT/evaluation.csv    each seed's greedy evaluation against always-accept, per variant
    OUT/refiner_gain.csv  with ``refiner_gain``: the refiner's Q gain per decision and K at
                          the kept checkpoints of one run (``marketsim.lab.refiner_gains``)
    OUT/report.md, *.png  the figures and the table of results (``experiment.report``)

Each variant's run is ``marketsim run OUT/scenarios/<v>.yaml --seeds S --out OUT/runs/<v>``
(or ``--resume`` once it has checkpoints), a command task of ``marketsim.lab.backends`` with
its output in ``OUT/logs/<v>.log``: a crash or a Ctrl-C costs at most the days since each
run's last checkpoint, and rerunning the command continues every run from there (``marketsim
run --resume``'s guarantee: the same bytes as an uninterrupted run). ``workers`` runs go at
once, as subprocesses here (local) or Ray tasks on the cluster's nodes, which must share the
output folder's file system (one machine always does). A variant's results do not depend on
the backend or the workers: each run is the same command.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marketsim.files import LOCK_FILE, FolderInUse, folder_lock, write_text_atomic
from marketsim.lab.backends import BackendError, Command, CommandResult, check_backend, run_tasks
from marketsim.lab.checkpoints import list_checkpoints
from marketsim.lab.configfile import differences
from marketsim.lab.experiment.config import Budget, Experiment, ExperimentError
from marketsim.lab.experiment.tables import REFINER_GAIN_FILE, write_table
from marketsim.lab.refiner_gains import COLUMNS as GAIN_COLUMNS
from marketsim.lab.refiner_gains import refiner_gains
from marketsim.lab.rundir import SEEDS_FILE, seed_dir
from marketsim.lab.runs import evaluated_checkpoint

EXPERIMENT_FILE = "experiment.json"
VERSION = 1
LOG_TAIL = 20  # lines of a failed run's log repeated in the error


@dataclass(frozen=True)
class VariantRun:
    """One variant's run over seeds: the command that (re)starts it and where it writes."""

    variant: str
    scenario: Path
    out: Path
    log: Path
    seeds: tuple[int, ...]
    episodes: int
    evaluates: bool
    threads: int

    def finished(self) -> bool:
        """Whether the run is complete: every seed trained for ``episodes``, checkpointed,
        evaluated (if it has learners and evaluation days) and reported."""
        if not (self.out / "report.md").is_file():
            return False
        for s in self.seeds:
            run = seed_dir(self.out, s)
            held = list_checkpoints(run)
            if not held or held[-1].episodes != self.episodes or not (run / "report.md").is_file():
                return False
            if self.evaluates and evaluated_checkpoint(run) != self.episodes:
                return False
        return True

    def command(self) -> list[str]:
        """``marketsim run`` to start the run, or to resume it once it has checkpoints."""
        common = ["--threads", str(self.threads), "--no-progress"]
        if resumable(self.out, self.seeds):
            return [
                sys.executable,
                "-m",
                "marketsim",
                "run",
                "--out",
                str(self.out),
                "--resume",
            ] + common
        seeds = ",".join(str(s) for s in self.seeds)
        return [
            sys.executable, "-m", "marketsim", "run", str(self.scenario),
            "--seeds", seeds, "--out", str(self.out),
        ] + common  # fmt: skip


@dataclass(frozen=True)
class ExperimentOutcome:
    """What ``run_experiment`` did: the folder, the variants it ran now, those it found done."""

    out_dir: Path
    ran: list[str]
    done_before: list[str]
    seconds: float


def default_out_dir(experiment: Experiment, budget: str) -> Path:
    return Path("runs") / "experiments" / experiment.name / budget


def variant_runs(experiment: Experiment, budget: Budget, out: Path) -> list[VariantRun]:
    runs = []
    for v in experiment.variants:
        scenario = _scenario_of(experiment, v, budget)
        runs.append(
            VariantRun(
                variant=v,
                scenario=out / "scenarios" / f"{v}.yaml",
                out=out / "runs" / v,
                log=out / "logs" / f"{v}.log",
                seeds=budget.seeds,
                episodes=budget.episodes,
                evaluates=bool(scenario.learners) and scenario.evaluation.episodes > 0,
                threads=experiment.threads,
            )
        )
    return runs


def resumable(run_out: Path, seeds: Sequence[int]) -> bool:
    """Whether a variant's seeds folder exists and every seed has a checkpoint to go on from."""
    if not (run_out / SEEDS_FILE).is_file():
        return False
    return all(list_checkpoints(seed_dir(run_out, s)) for s in seeds)


def run_experiment(
    experiment: Experiment,
    budget: str,
    out_dir: str | Path | None = None,
    *,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    progress: bool = True,
    report: bool = True,
) -> ExperimentOutcome:
    """Run (or continue) every variant of ``experiment`` on ``budget``, then write the
    results and the report.

    Raises:
        ExperimentError: an unknown budget, an output folder holding another experiment, or a
            variant's run that failed (the message ends with its log's last lines).
        KeyboardInterrupt: on Ctrl-C, after every running variant checkpointed and stopped;
            what finished is in the results; rerunning continues.
    """
    chosen = experiment.budget(budget)
    try:
        check_backend(backend, address, workers)
    except BackendError as err:
        raise ExperimentError("", str(err)) from None
    out = Path(out_dir) if out_dir is not None else default_out_dir(experiment, budget)
    _check_empty_or_ours(out)
    try:
        with folder_lock(out):  # one process per experiment folder
            return _run_locked(experiment, chosen, out, backend, workers, address, progress, report)
    except FolderInUse as err:
        raise ExperimentError("", str(err)) from None


def _run_locked(
    experiment: Experiment,
    chosen: Budget,
    out: Path,
    backend: str,
    workers: int,
    address: str | None,
    progress: bool,
    report: bool,
) -> ExperimentOutcome:
    _claim(out, _description(experiment, chosen))
    runs = variant_runs(experiment, chosen, out)
    for run in runs:
        run.scenario.parent.mkdir(exist_ok=True)
        write_text_atomic(run.scenario, _scenario_text(experiment, run.variant, chosen))
    todo = [r for r in runs if not r.finished()]
    for run in todo:
        if run.out.exists() and not resumable(run.out, run.seeds):
            shutil.rmtree(run.out)  # started, but nothing to go on from
    start = time.perf_counter()
    say = print if progress else (lambda *a, **k: None)
    try:
        if todo:
            _train(todo, backend=backend, workers=workers, address=address, say=say)
        if experiment.refiner_gain is not None:
            _score_refiner(experiment, chosen, out, say)
    finally:
        if report:
            from marketsim.lab.experiment.report import write_report  # matplotlib: only to report

            write_report(experiment, chosen, out)
    done_before = [r.variant for r in runs if r not in todo]
    return ExperimentOutcome(
        out, [r.variant for r in todo], done_before, time.perf_counter() - start
    )


# --------------------------------------------------------------------------- the folder


def _description(experiment: Experiment, budget: Budget) -> dict[str, Any]:
    return {
        "version": VERSION,
        "experiment": experiment.name,
        "budget": {
            "name": budget.name,
            "seeds": list(budget.seeds),
            "episodes": budget.episodes,
            "evaluation": budget.evaluation,
        },  # fmt: skip
        "threads": experiment.threads,
        "variants": {v: experiment.settings[v] for v in experiment.variants},
        "scenarios": {
            v: _scenario_of(experiment, v, budget).to_dict() for v in experiment.variants
        },
    }


def _claim(out: Path, description: dict[str, Any]) -> None:
    """Write ``experiment.json``, or check that the folder holds this same experiment."""
    path = out / EXPERIMENT_FILE
    if path.is_file():
        try:
            held = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            raise ExperimentError("", f"{path}: not readable; use another --out") from None
        changed = differences(held, json.loads(json.dumps(description)))
        if changed:
            where = ", ".join(key for key, _, _ in changed[:3])
            raise ExperimentError(
                "",
                f"{out} holds another experiment or budget (differs at {where}); use another --out",
            )
        return
    write_text_atomic(path, json.dumps(description, indent=1, sort_keys=True) + "\n")


def _check_empty_or_ours(out: Path) -> None:
    """Refuse a folder that holds something other than an experiment."""
    if (out / EXPERIMENT_FILE).is_file() or not out.exists():
        return
    if not out.is_dir() or any(p.name != LOCK_FILE for p in out.iterdir()):
        raise ExperimentError(
            "", f"{out} exists and is not an experiment's folder; use another --out"
        )


def _scenario_of(experiment: Experiment, variant: str, budget: Budget) -> Any:
    scenario = experiment.scenarios[variant]
    changes: dict[str, Any] = {"training.episodes": budget.episodes}
    gain = experiment.refiner_gain
    if gain is not None and gain.variant == variant:
        kept = sorted({*scenario.training.keep_checkpoints, *gain.checkpoints_of(budget)})
        changes["training.keep_checkpoints"] = kept
    if budget.evaluation is not None:
        changes["evaluation.episodes"] = budget.evaluation
    return scenario.with_(changes)


def _scenario_text(experiment: Experiment, variant: str, budget: Budget) -> str:
    header = (
        f"# Variant {variant!r} of experiment {experiment.name!r} ({budget.name} budget), "
        f"from {experiment.source}: the base scenario {experiment.base} with "
        f"{experiment.settings[variant] or 'no change'}.\n"
    )
    return header + _scenario_of(experiment, variant, budget).to_yaml()


def _score_refiner(
    experiment: Experiment, budget: Budget, out: Path, say: Callable[..., None]
) -> None:
    """Write ``refiner_gain.csv`` once the scored run is done (kept if already written: the
    checkpoints it reads do not change)."""
    gain = experiment.refiner_gain
    path = out / REFINER_GAIN_FILE
    checkpoints = gain.checkpoints_of(budget)
    if path.is_file() or not checkpoints:
        return
    say(f"experiment: refiner gain of {gain.variant} at checkpoints {list(checkpoints)}")
    run = seed_dir(out / "runs" / gain.variant, gain.seed_of(budget))
    frame = refiner_gains(run, checkpoints, gain.steps, days=gain.days, threads=experiment.threads)
    write_table(path, frame, GAIN_COLUMNS)


# --------------------------------------------------------------------------- the runs


def _train(
    runs: list[VariantRun],
    *,
    backend: str,
    workers: int,
    address: str | None,
    say: Callable[..., None],
) -> None:
    """Every variant's run a command of ``marketsim.lab.backends``, at most ``workers`` at
    once; a stop (Ctrl-C, SIGTERM) has each stop after its checkpoint."""
    by_variant = {run.variant: run for run in runs}
    failed: list[tuple[VariantRun, int | None, str]] = []  # (run, exit code, traceback)

    def finished(variant: Hashable, result: CommandResult) -> None:
        if result.returncode == 0:
            say(f"experiment: {variant}: done")
        else:
            failed.append((by_variant[variant], result.returncode, ""))

    def crashed(variant: Hashable, details: str) -> None:  # did not start, or its task died
        failed.append((by_variant[variant], None, details))

    seeds = len(runs[0].seeds)
    say(f"experiment: training {', '.join(by_variant)} ({seeds} seed(s) each), {workers} at a time")
    run_tasks(
        [Command(run.variant, tuple(run.command()), run.log) for run in runs],
        finished,
        on_failure=crashed,
        backend=backend,
        workers=workers,
        threads=runs[0].threads,
        address=address,
    )
    _raise_failures(failed)


def _raise_failures(failed: list[tuple[VariantRun, int | None, str]]) -> None:
    if not failed:
        return
    if any(code == 130 for _, code, _ in failed):
        raise KeyboardInterrupt  # a run was stopped from outside: as a Ctrl-C
    run, code, details = failed[0]
    others = f" (and {len(failed) - 1} other variant(s))" if len(failed) > 1 else ""
    if code is None:
        last = details.strip().splitlines()[-1] if details.strip() else "no details"
        raise ExperimentError("", f"variant {run.variant!r} could not run{others}: {last}")
    tail = run.log.read_text(encoding="utf-8").splitlines()[-LOG_TAIL:] if run.log.is_file() else []
    last = next((line for line in reversed(tail) if line.strip()), "")
    raise ExperimentError(
        "", f"variant {run.variant!r} failed (exit {code}){others}: {last.strip()} (log: {run.log})"
    )
