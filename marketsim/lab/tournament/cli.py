"""The ``tournament`` verb of the ``marketsim`` command line.

``marketsim tournament FILE [--backend local|ray] [--workers N] [--address ADDR] [--out DIR]
[--no-progress] [--replay-changed]`` plays every match of the tournament in FILE not yet
recorded in DIR (default ``runs/tournaments/<name>``), then writes ``DIR/results.csv`` and
the report. Running the same command again after an interruption plays only the missing
matches; for a ladder (``entrants_from``), after adding a folder, only the new entrant's.

Wiring into ``marketsim/lab/cli.py``::

    from marketsim.lab.tournament.cli import add_cli, run_cli    # in build_parser():
    add_cli(verbs)
    ...
    if args.command == "tournament":                         # in main():
        try:
            return run_cli(args)
        except TournamentError as err:                       # from marketsim.lab.tournament
            fail(str(err))

Until then, ``python -m marketsim.lab.tournament FILE ...`` runs the same verb (``main``).

Exit codes: 0 done; 1 some matches raised (their tracebacks are in ``DIR/failures/``; the
rest are recorded and reported; rerunning retries them); 2 bad input or DIR in use by
another process (``TournamentError``, one line); 130 interrupted by Ctrl-C or SIGTERM
(finished matches are kept; rerun to continue).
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
    add_trust_flag,
    positive,
    quote,
    run_verb,
)
from marketsim.lab.tournament.config import TournamentError, load_tournament
from marketsim.lab.tournament.play import default_out_dir, read_records, run_tournament

EXIT_FAILED_MATCHES = 1


def add_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``tournament`` verb to ``marketsim``'s subparsers; returns its parser.

    The parser's defaults carry ``handler=run_cli``, so a dispatcher may call
    ``args.handler(args)``.
    """
    parser = subparsers.add_parser(
        "tournament",
        help="play a tournament of policies (cross-play, seats, backgrounds, seeds) and "
        "write a ranking report",
        description="Play every match (entrant, seat, background, seed) of a tournament "
        "file not yet recorded in the output folder: learning entrants train in their seat, "
        "then all are evaluated greedily on the same days. Writes DIR/results.csv, "
        "DIR/report.md and DIR/report.html. Rerun the same command to resume.",
    )
    parser.add_argument("file", type=Path, metavar="FILE", help="tournament YAML file")
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool (default); ray: Ray tasks (pip install 'marketsim[ray]')",
    )
    parser.add_argument(
        "--workers",
        type=positive,
        metavar="N",
        help="matches played at once (default: the cores available)",
    )
    parser.add_argument(
        "--address",
        metavar="ADDR",
        help="with --backend ray: join the running Ray cluster at ADDR (e.g. auto, "
        "ray://head:10001) instead of starting one on this machine",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output folder (default: runs/tournaments/<name>); an existing one with the "
        "same tournament is resumed",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--replay-changed",
        action="store_true",
        help="a ladder entrant whose folder changed since its matches were recorded in DIR: "
        "drop those matches and play them again (without it, the command stops and names it)",
    )
    add_trust_flag(parser)
    parser.set_defaults(handler=run_cli)
    return parser


def run_cli(args: argparse.Namespace) -> int:
    """Run the verb. Returns the exit code.

    Raises:
        TournamentError: bad input (invalid file, an output folder holding another
            tournament, Ray asked for but not installed); print it as one line, exit 2.
    """
    try:  # before anything runs: --address without Ray, the one-line install hint
        check_backend(args.backend, args.address)
    except BackendError as err:
        raise TournamentError("", str(err)) from None
    try:
        tournament = load_tournament(args.file)
    except TournamentError as err:
        if err.field:  # name the file, as `marketsim run` does for scenarios
            raise TournamentError("", f"{args.file}: {err}", args.file) from None
        raise
    out = args.out if args.out is not None else default_out_dir(tournament)
    workers = args.workers or available_cores()
    if workers * tournament.threads > available_cores() and args.address is None:
        print(
            f"marketsim: note: {workers} workers x {tournament.threads} threads exceed the "
            f"{available_cores()} cores here; matches will slow each other down",
            file=sys.stderr,
        )
    try:
        with SigtermAsInterrupt():
            outcome = run_tournament(
                tournament,
                out,
                backend=args.backend,
                workers=workers,
                address=args.address,
                progress=not args.no_progress,
                replay_changed=args.replay_changed,
            )
    except KeyboardInterrupt:
        done = len(read_records(out, tournament)) if out.is_dir() else 0
        command = f"marketsim tournament {quote(args.file)} --out {quote(out)}"
        print(
            f"marketsim: interrupted: {done} of {len(tournament.matches())} matches recorded in "
            f"{out}; continue with: {command}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    skipped = f", {outcome.recorded_before} already recorded" if outcome.recorded_before else ""
    print(f"played {outcome.played} of {outcome.matches} matches{skipped}")
    print(f"results: {outcome.results}")
    if outcome.report is not None:
        print(f"report: {outcome.report}")
    if outcome.failed:
        print(
            f"marketsim: {len(outcome.failed)} match(es) failed, first {outcome.failed[0].key}: "
            f"see {out / 'failures'}; rerun the command to retry them",
            file=sys.stderr,
        )
        return EXIT_FAILED_MATCHES
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m marketsim.lab.tournament FILE ...``: the verb on its own."""
    return run_verb("tournament", add_cli, (TournamentError,), argv)
