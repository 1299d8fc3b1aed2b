"""What every ``marketsim`` verb's parser shares: one-line errors, exit codes, argument types,
and running one verb on its own (``python -m marketsim.calibration.cli``, ...).

The standard library, and from the project only ``agents.checkpoint``'s name of the variable
that ``--trust-checkpoints`` sets (``TRUST_VARIABLE``): light enough for every room's CLI
(``calibrate`` and ``synth-logs`` too) to use it without loading torch or the harness.
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from agents.checkpoint import TRUST_VARIABLE

EXIT_OK = 0
EXIT_USAGE = 2  # argparse's code for bad input
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell convention


class OneLineParser(argparse.ArgumentParser):
    """argparse, but errors are one line without the usage block."""

    def error(self, message: str) -> NoReturn:
        fail(message)


def fail(message: str) -> NoReturn:
    """Print ``marketsim: error: <message>`` on one line (whatever the message holds: YAML
    errors may span several) and exit with ``EXIT_USAGE``."""
    print(f"marketsim: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low`` (and <= ``high``)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low or (high is not None and value > high):
            bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
            raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {text!r}")
        return value

    return parse


count = integer(0)  # an integer >= 0
positive = integer(1)  # an integer >= 1


def run_verb(
    verb: str,
    add: Callable[[Any], Any],
    errors: tuple[type[Exception], ...],
    argv: Sequence[str] | None = None,
) -> int:
    """Run one verb with its own parser: ``add(subparsers)`` adds it (with ``handler`` as a
    default), ``errors`` become one-line errors."""
    parser = OneLineParser(prog="marketsim")
    verbs = parser.add_subparsers(dest="command", parser_class=OneLineParser)
    add(verbs)
    args = parser.parse_args([verb, *(sys.argv[1:] if argv is None else argv)])
    apply_trust_flag(args)
    try:
        return args.handler(args)
    except errors as err:
        fail(str(err))


def add_trust_flag(parser: argparse.ArgumentParser) -> None:
    """``--trust-checkpoints``: load old, pickle-based checkpoints and SB3 zips
    (``docs/training.md``)."""
    parser.add_argument(
        "--trust-checkpoints",
        action="store_true",
        help="also load checkpoints that can run code while they load (the old pickle-based "
        "format, Stable-Baselines3 zips): only for files from a source you trust",
    )


def apply_trust_flag(args: argparse.Namespace) -> None:
    """With ``--trust-checkpoints``, trust old checkpoints in this process and the workers it
    starts (``MARKETSIM_TRUST_CHECKPOINTS=1``); warnings about them print as one line."""
    if getattr(args, "trust_checkpoints", False):
        os.environ[TRUST_VARIABLE] = "1"
    original = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        if category.__name__ == "UntrustedCheckpointWarning":
            print(f"marketsim: warning: {message}", file=sys.stderr, flush=True)
        else:
            original(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def quote(path: Path | str) -> str:
    """A path as a shell word, for the commands the messages suggest."""
    return shlex.quote(str(path))


class SigtermAsInterrupt:
    """SIGTERM raises KeyboardInterrupt in the main thread while the block runs, so a verb that
    runs workers (a pool, subprocesses) stops them as on Ctrl-C instead of orphaning them."""

    def __enter__(self) -> SigtermAsInterrupt:
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGTERM, self._raise)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)

    @staticmethod
    def _raise(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt
