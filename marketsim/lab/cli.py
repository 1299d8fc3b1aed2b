"""The ``marketsim`` command line.

``marketsim run SCENARIO [--episodes N] [--seed S] [--out DIR] [--checkpoint-every N]
[--threads N] [--no-progress]`` plays a scenario and writes its run folder
(``docs/outputs.md``): learning platforms train, checkpoints go to ``DIR/checkpoints/``, and a
run with learners ends with a greedy evaluation; then it prints where the report is.

``marketsim run [SCENARIO] --out DIR --resume [--episodes N]`` continues the run in DIR from
its newest checkpoint (``docs/training.md``): the scenario is ``DIR/config.yaml`` (a SCENARIO
given must match it), ``--episodes N`` sets the total and so may extend the run.

``marketsim agents [KIND ...] [--json]`` lists the agent kinds available (built-in, and those
of installed packages), with their source, doc and parameters; named kinds or classes only,
checking that they load.

``marketsim evaluate RUN_DIR [--episodes N] [--seed S]`` evaluates the newest checkpoint of a
run greedily against always_accept, fixed_ratio 0.3 and threshold in the same seat, writes
``RUN_DIR/evaluation.csv`` and rewrites the report.

Exit codes: 0 done (also: ``--resume`` on a run that is complete); 2 bad input (missing or
invalid scenario, bad flag value, an output folder that already holds a run, nothing to
resume), reported as one line ``marketsim: error: <message>`` on stderr with no traceback;
130 interrupted by SIGINT or SIGTERM: the episode in flight is finished, a checkpoint and the
report are written, and one line says how to resume (a second Ctrl-C stops at once). An
existing run folder is never deleted or overwritten by ``run`` without ``--resume``: ``--out``
must name a new or empty folder, or one without a run's files.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

import agents
from marketsim.calibration import cli as calibration_cli
from marketsim.calibration import synthlogs
from marketsim.calibration.logs import CalibrationError
from marketsim.lab import verbs
from marketsim.lab.cliargs import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    OneLineParser,
    add_trust_flag,
    apply_trust_flag,
    count,
    fail,
    positive,
    quote,
)
from marketsim.lab.evaluation import EvaluationError
from marketsim.lab.experiment.cli import add_cli as add_experiment_cli
from marketsim.lab.experiment.config import ExperimentError
from marketsim.lab.faults import fault_summary
from marketsim.lab.rundir import ResumeError
from marketsim.lab.runner import RunDirError
from marketsim.lab.scenario import ScenarioError, load_scenario
from marketsim.lab.seed_runs import SeedsOutcome
from marketsim.lab.signals import RunInterrupted
from marketsim.lab.tournament.cli import add_cli as add_tournament_cli
from marketsim.lab.tournament.config import TournamentError
from marketsim.schema import parse_seeds


def _seeds(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (verbs as subcommands: ``run``, ``evaluate``, ``agents``,
    ``calibrate``, ``synth-logs``, ``tournament``, ``experiment``)."""
    parser = OneLineParser(
        prog="marketsim",
        description="Ride-hailing platforms competing through one integrator: run scenarios.",
    )
    verbs = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    verbs.required = True
    run = verbs.add_parser(
        "run",
        help="play (and train) a scenario and write a run folder with metrics and a report",
        description="Play a scenario's episodes, training its learning platforms; write "
        "config.yaml, metrics.csv, traces.npz, checkpoints/ and report.md (with figures) into "
        "a run folder. With --resume, continue the run in --out DIR from its newest checkpoint.",
    )
    run.add_argument(
        "scenario",
        metavar="SCENARIO",
        nargs="?",
        help="scenario YAML file (optional with --resume: DIR/config.yaml is used)",
    )
    run.add_argument(
        "--episodes",
        type=positive,
        metavar="N",
        help="episodes (days) to play (default: the scenario's training.episodes); "
        "with --resume, the run's total",
    )
    run.add_argument(
        "--seed", type=count, metavar="S", help="root seed (default: the scenario's seed)"
    )
    run.add_argument(
        "--seeds",
        type=_seeds,
        metavar="LIST",
        help="run on several seeds (0-4, or 0,3,7): one run folder per seed in --out DIR, "
        "the learners of all seeds trained as one batched population, a report over seeds",
    )
    run.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="run folder (default: <output.dir>/<scenario name>/<YYYYmmdd-HHMMSS>)",
    )
    run.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out DIR from its newest checkpoint",
    )
    run.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change one scenario key for this run, without editing the file: a dotted path "
        "and a YAML value (--set training.episodes=20 --set "
        "platforms.platform_1.params.actor_lr=1e-4); validated as the file is, recorded in "
        "the run's config.yaml; repeatable",
    )
    run.add_argument(
        "--checkpoint-every",
        type=count,
        metavar="N",
        help="episodes between checkpoints (default: the scenario's training.checkpoint_every; "
        "0 = only at the end and on Ctrl-C)",
    )
    run.add_argument(
        "--threads",
        type=positive,
        metavar="N",
        help="torch threads of the learners (default: 1, the fastest on a shared machine; "
        "2 is ~1.35x faster on 2 idle cores; on --resume, the run's)",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_trust_flag(run)

    evaluate = verbs.add_parser(
        "evaluate",
        help="greedy evaluation of a run's trained policies against rules in the same seat",
        description="Restore the newest checkpoint of RUN_DIR and play, on fresh days, each "
        "learning platform's policy without exploration beside always_accept, fixed_ratio 0.3 "
        "and threshold in its seat (same days for all: paired differences). Writes "
        "RUN_DIR/evaluation.csv and rewrites RUN_DIR/report.md.",
    )
    evaluate.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run folder")
    evaluate.add_argument(
        "--episodes",
        type=positive,
        metavar="N",
        help="evaluation days (default: the scenario's evaluation.episodes)",
    )
    evaluate.add_argument(
        "--seed",
        type=count,
        metavar="S",
        help="root seed of the evaluation days (default: the run's seed; the days never "
        "coincide with training days)",
    )
    evaluate.add_argument("--threads", type=positive, metavar="N", help="torch threads")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_trust_flag(evaluate)

    listing = verbs.add_parser(
        "agents",
        help="list the agent kinds available here, with their source, doc and parameters",
        description="List every agent kind: the built-in ones and those of installed "
        "packages (entry-point group marketsim.agents), each with where it comes from, the "
        "summary of its doc and its parameters with their defaults. Name kinds (or "
        "classes: package.module:ClassName, path/to/file.py:ClassName) to describe only "
        "those, which also checks that they load.",
    )
    listing.add_argument(
        "kinds", nargs="*", metavar="KIND", help="kinds or classes to describe (default: all)"
    )
    listing.add_argument("--json", action="store_true", help="one JSON list instead of text")
    listing.set_defaults(handler=_agents)

    # Verbs that bring their own parser and handler (set as ``args.handler``).
    calibration_cli.add_cli(verbs)
    synthlogs.add_cli(verbs)
    add_tournament_cli(verbs)
    add_experiment_cli(verbs)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``marketsim`` and ``python -m marketsim``. Returns the exit code."""
    args = build_parser().parse_args(argv)
    apply_trust_flag(args)
    handler = getattr(args, "handler", None)
    if handler is not None:
        try:
            return handler(args)
        except (CalibrationError, ExperimentError, TournamentError) as err:
            fail(str(err))
        except KeyboardInterrupt:
            print("marketsim: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
    try:
        if args.command == "run":
            return _resume(args) if args.resume else _run(args)
        if args.command == "evaluate":
            return _evaluate(args)
    except KeyboardInterrupt:  # before a run folder existed (e.g. while loading): nothing lost
        print("marketsim: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    fail(f"unknown command {args.command!r}")


def _agents(args: argparse.Namespace) -> int:
    """``marketsim agents``: the catalogue (``agents.user.catalogue``); exit 2 if a kind
    named on the command line cannot be loaded."""
    found = [agents.user.describe(k) for k in args.kinds] if args.kinds else agents.user.catalogue()
    if args.json:
        print(json.dumps([info.to_dict() for info in found], indent=1, default=repr))
    else:
        for info in found:
            print(f"{info.kind}  [{info.source}]")
            if info.error is not None:
                print(f"    cannot load: {info.error}")
                continue
            shown = ", ".join(f"{name}={value!r}" for name, value in info.params.items())
            for text in (info.doc, f"params: {shown or 'none'}"):
                if text:
                    print(
                        textwrap.fill(text, 100, initial_indent=" " * 4, subsequent_indent=" " * 4)
                    )
    broken = [info for info in found if info.error is not None]
    if args.kinds and broken:
        fail(f"{broken[0].kind}: {broken[0].error}")
    return EXIT_OK


def _run(args: argparse.Namespace) -> int:
    if args.scenario is None:
        fail("the following arguments are required: SCENARIO (or --out DIR --resume)")
    if args.seeds is not None and args.seed is not None:
        fail("--seed and --seeds exclude each other: --seeds gives every seed")
    if args.out is not None:
        try:  # before loading anything: refuse an occupied folder at once
            verbs.check_out_dir(args.out, args.seeds)
        except RunDirError as err:
            fail(f"{err} (to continue it: marketsim run --out {quote(args.out)} --resume)")
    try:
        scenario = load_scenario(args.scenario, args.settings)
    except ScenarioError as err:
        fail(f"{args.scenario}: {err}" if err.field else str(err))
    try:
        run_dir = verbs.start(
            scenario,
            seeds=args.seeds,
            seed=args.seed,
            episodes=args.episodes,
            out_dir=args.out,
            progress=not args.no_progress,
            checkpoint_every=args.checkpoint_every,
            threads=args.threads,
        )
    except (RunDirError, ScenarioError, ValueError) as err:
        fail(str(err))
    except RunInterrupted as stop:
        return _interrupted(stop)
    print(f"report: {run_dir / 'report.md'}")
    _warn_faults(run_dir)
    return EXIT_OK


def _warn_faults(run_dir: Path) -> None:
    """A line on stderr if the run's out-of-process agents faulted (``faults.csv``)."""
    summary = fault_summary(run_dir)
    if summary is not None:
        print(f"marketsim: warning: {summary}", file=sys.stderr)


def _resume(args: argparse.Namespace) -> int:
    if args.out is None:
        fail("--resume needs --out DIR, the run folder to continue")
    if args.settings:
        fail("--set changes a new run's scenario; a resumed run keeps its config.yaml")
    try:
        outcome = verbs.resume(
            args.out,
            scenario=args.scenario,
            seeds=args.seeds,
            seed=args.seed,
            episodes=args.episodes,
            checkpoint_every=args.checkpoint_every,
            threads=args.threads,
            progress=not args.no_progress,
        )
    except ScenarioError as err:
        where = args.scenario or args.out / "config.yaml"
        fail(f"{where}: {err}" if err.field else str(err))
    except (ResumeError, ValueError) as err:
        fail(str(err))
    except RunInterrupted as stop:
        return _interrupted(stop)
    if isinstance(outcome, SeedsOutcome):
        if outcome.was_complete:
            print(
                f"{outcome.out_dir} is complete: {outcome.episodes} episode(s) on each of "
                f"{len(outcome.seeds)} seeds, checkpointed and evaluated; nothing to resume"
            )
            return EXIT_OK
        print(
            f"resumed {len(outcome.seeds)} seeds from their checkpoint after episode "
            f"{outcome.resumed_from}: played {outcome.played} episode(s) each, "
            f"{outcome.episodes} in all"
        )
        print(f"report: {outcome.out_dir / 'report.md'}")
        return EXIT_OK
    if outcome.was_complete:
        print(
            f"{outcome.run_dir} is complete: {outcome.episodes} of {outcome.episodes} "
            "episode(s) played, checkpointed and evaluated; nothing to resume "
            f"(--episodes N > {outcome.episodes} extends it)"
        )
        return EXIT_OK
    print(
        f"resumed from the checkpoint after episode {outcome.resumed_from}: played "
        f"{outcome.played} episode(s), {outcome.episodes} in all"
        + ("; evaluated" if outcome.evaluated else "")
    )
    print(f"report: {outcome.run_dir / 'report.md'}")
    _warn_faults(outcome.run_dir)
    return EXIT_OK


def _evaluate(args: argparse.Namespace) -> int:
    try:
        done = verbs.evaluate(
            args.run_dir,
            episodes=args.episodes,
            seed=args.seed,
            progress=not args.no_progress,
            threads=args.threads,
        )
    except ScenarioError as err:
        fail(f"{args.run_dir / 'config.yaml'}: {err}" if err.field else str(err))
    except (EvaluationError, ResumeError, ValueError) as err:
        fail(str(err))
    except KeyboardInterrupt:
        print(
            "marketsim: evaluation interrupted; a run's evaluation.csv is written only once "
            "all its days are played",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if done.evaluation is not None:
        print(f"evaluation: {done.evaluation}")
    print(f"report: {done.report}")
    _warn_faults(Path(args.run_dir))
    return EXIT_OK


def _interrupted(stop: RunInterrupted) -> int:
    """The one line after SIGINT / SIGTERM: what was kept and how to go on."""
    run_dir, done, checkpoint = stop.run_dir, stop.episodes_done, stop.checkpoint
    command = f"marketsim run --out {quote(run_dir)} --resume"
    if stop.during == "evaluation":
        message = (
            f"interrupted during the evaluation, after {done} finished and checkpointed "
            f"episode(s); finish with: {command}"
        )
    elif checkpoint is None:
        message = (
            f"interrupted after {done} finished episode(s), before any checkpoint; results in "
            f"{run_dir}, but the run cannot be resumed"
        )
    else:
        lost = "" if checkpoint == done else f" (episodes after {checkpoint} are replayed)"
        message = (
            f"interrupted after {done} finished episode(s), checkpoint after episode "
            f"{checkpoint}{lost}; resume with: {command}"
        )
    print(f"marketsim: {message}", file=sys.stderr)
    return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
