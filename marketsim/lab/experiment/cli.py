"""The ``experiment`` verb of the ``marketsim`` command line.

``marketsim experiment FILE [--budget quick|paper|...] [--out DIR] [--resume] [--backend
local|ray] [--workers N] [--address ADDR] [--no-progress]`` trains every variant of the
experiment in FILE on the budget's seeds (each variant a ``marketsim run --seeds``), then
writes ``DIR/results.csv``, ``DIR/evaluation.csv``, the figures and ``DIR/report.md``. The
same command after an interruption continues every variant from its checkpoints (``--resume``
says so explicitly; without it a folder holding the same experiment is resumed too, as
tournaments are).

Exit codes: 0 done; 2 bad input or a variant's run that failed (``ExperimentError``, one
line naming its log); 130 interrupted (every run checkpointed; rerun to continue).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from marketsim.lab.backends import BackendError, available_cores, check_backend
from marketsim.lab.cliargs import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    SigtermAsInterrupt,
    positive,
    quote,
    run_verb,
)
from marketsim.lab.experiment.config import ExperimentError, load_experiment
from marketsim.lab.experiment.run import EXPERIMENT_FILE, default_out_dir, run_experiment


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``experiment`` verb to ``marketsim``'s subparsers (``handler=run_cli``)."""
    parser = subparsers.add_parser(
        "experiment",
        help="train the variants of an experiment on several seeds and draw its figures",
        description="Train every variant of an experiment file (a base scenario with some "
        "keys changed) on the seeds of a budget, each variant as one `marketsim run --seeds`, "
        "then write DIR/results.csv, DIR/evaluation.csv, the figures and DIR/report.md. "
        "Rerun the same command to continue after an interruption (docs/reproduction.md).",
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="experiment YAML file")
    parser.add_argument(
        "--budget",
        default="quick",
        metavar="NAME",
        help="which budget of the file (default: quick)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output folder (default: runs/experiments/<name>/<budget>)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the experiment in --out DIR (it must hold this experiment already)",
    )
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: variants as subprocesses on this machine (default); ray: Ray tasks, on "
        "nodes that share the output folder",
    )
    parser.add_argument(
        "--workers",
        type=positive,
        metavar="N",
        help="variants trained at once (default: the cores available / the threads of a run)",
    )
    parser.add_argument(
        "--address", metavar="ADDR", help="with --backend ray: the Ray cluster to join"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress lines")
    parser.set_defaults(handler=run_cli)
    return parser


def run_cli(args: argparse.Namespace) -> int:
    """Run the verb; returns the exit code.

    Raises:
        ExperimentError: bad input or a failed variant; print it as one line, exit 2.
    """
    try:  # before anything runs: --address without Ray, the one-line install hint
        check_backend(args.backend, args.address)
    except BackendError as err:
        raise ExperimentError("", str(err)) from None
    try:
        experiment = load_experiment(args.file)
    except ExperimentError as err:
        if err.field:
            raise ExperimentError("", f"{args.file}: {err}", args.file) from None
        raise
    budget = experiment.budget(args.budget)
    out = args.out if args.out is not None else default_out_dir(experiment, budget.name)
    if args.resume and not (out / EXPERIMENT_FILE).is_file():
        raise ExperimentError("", f"--resume: {out} holds no experiment to continue")
    workers = args.workers or max(1, available_cores() // experiment.threads)
    try:
        with SigtermAsInterrupt():
            outcome = run_experiment(
                experiment,
                budget.name,
                out,
                backend=args.backend,
                workers=workers,
                address=args.address,
                progress=not args.no_progress,
            )
    except KeyboardInterrupt:
        command = (
            f"marketsim experiment {quote(args.file)} --budget {budget.name} --out {quote(out)}"
        )
        print(
            f"marketsim: interrupted: every running variant checkpointed; the report shows what "
            f"finished; continue with: {command}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    done = f", {len(outcome.done_before)} done before" if outcome.done_before else ""
    print(f"trained {len(outcome.ran)} variant(s){done} in {outcome.seconds:.0f} s")
    print(f"report: {out / 'report.md'}")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m marketsim.lab.experiment.cli FILE ...``: the verb on its own."""
    return run_verb("experiment", add_cli, (ExperimentError,), argv)
