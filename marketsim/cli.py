"""The ``marketsim`` command line.

``marketsim run SCENARIO [--episodes N] [--seed S] [--out DIR] [--no-progress]`` plays a
scenario and writes its run folder (``docs/outputs.md``), then prints where the report is.

Exit codes: 0 done; 2 bad input (missing or invalid scenario, bad flag value, an output folder
that already holds a run), reported as one line ``marketsim: error: <message>`` on stderr with
no traceback; 130 interrupted by Ctrl-C, after writing the episodes that had finished and
their report. An existing run folder is never deleted or overwritten: ``--out`` must name a
new or empty folder, or one without a run's files (``config.yaml``, ``metrics.csv``,
``traces.npz``, ``report.md``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

EXIT_OK = 0
EXIT_USAGE = 2  # argparse's code for bad input
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell convention


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line without the usage block."""

    def error(self, message: str) -> NoReturn:
        _fail(message)


def _fail(message: str) -> NoReturn:
    # Keep it to one line whatever the message holds (YAML errors may span several).
    line = " ".join(str(message).split())
    print(f"marketsim: error: {line}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def _integer(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < minimum:
        raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
    return value


def _count(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    return _integer(text, 0)


def _positive(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    return _integer(text, 1)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (verbs as subcommands; ``run`` for now)."""
    parser = _Parser(
        prog="marketsim",
        description="Ride-hailing platforms competing through one integrator: run scenarios.",
    )
    verbs = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    verbs.required = True
    run = verbs.add_parser(
        "run",
        help="play a scenario and write a run folder with metrics and a report",
        description="Play a scenario's episodes; write config.yaml, metrics.csv, traces.npz "
        "and report.md (with figures) into a run folder.",
    )
    run.add_argument("scenario", metavar="SCENARIO", help="scenario YAML file")
    run.add_argument(
        "--episodes",
        type=_positive,
        metavar="N",
        help="episodes (days) to play (default: the scenario's training.episodes)",
    )
    run.add_argument(
        "--seed", type=_count, metavar="S", help="root seed (default: the scenario's seed)"
    )
    run.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="run folder (default: <output.dir>/<scenario name>/<YYYYmmdd-HHMMSS>)",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``marketsim`` and ``python -m marketsim``. Returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        if args.command == "run":
            return _run(args)
    except KeyboardInterrupt:  # before a run folder existed (e.g. while loading): nothing lost
        print("marketsim: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    _fail(f"unknown command {args.command!r}")


def _run(args: argparse.Namespace) -> int:
    # Imported here so `marketsim --help` and flag errors answer without loading the model.
    from marketsim.runner import RunDirError, RunInterrupted, check_run_dir, run_scenario
    from marketsim.scenario import ScenarioError, load_scenario

    if args.out is not None:
        try:  # before loading anything: refuse an occupied folder at once
            check_run_dir(args.out)
        except RunDirError as err:
            _fail(str(err))
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as err:
        _fail(f"{args.scenario}: {err}" if err.field else str(err))
    try:
        run_dir = run_scenario(
            scenario,
            episodes=args.episodes,
            seed=args.seed,
            out_dir=args.out,
            progress=not args.no_progress,
        )
    except (RunDirError, ScenarioError) as err:
        _fail(str(err))
    except RunInterrupted as stop:
        print(
            f"marketsim: interrupted after {stop.episodes_done} finished episode(s); "
            f"results in {stop.run_dir}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    print(f"report: {run_dir / 'report.md'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
