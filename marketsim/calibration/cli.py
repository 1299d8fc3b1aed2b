"""``marketsim calibrate`` on the command line: its flags, and running a verb on its own
(``python -m marketsim.calibration.cli``).

The flags of the options are ``CalibrationOptions``' fields (each field's ``flag``, help and
default come from the model); argparse only reads their text as an integer, a number or a
``LAT,LNG`` pair, and the model checks the values, so a rule is written once
(``marketsim.calibration.options``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from marketsim.calibration.logs import CalibrationError
from marketsim.calibration.options import CalibrationOptions, check_zone
from marketsim.calibration.run import calibrate
from marketsim.calibration.summary import check_out, summary_paths, summary_text, write_outputs
from marketsim.lab.cliargs import run_verb
from marketsim.schema import ConfigError, field_default


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def _latlng(text: str) -> tuple[float, float]:
    try:
        lat, lng = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be LAT,LNG in degrees, got {text!r}") from None
    return lat, lng


def zone_name(text: str) -> str:
    """An argparse type: an IANA time zone name, by the options' rule (``synth-logs``)."""
    try:
        return check_zone(text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(err.problem) from None


# Each option's field -> how its flag's text is read (its checks are the model's).
OPTION_TYPES: dict[str, Callable[[str], Any]] = {
    "resolution": _integer,
    "center": _latlng,
    "radius": _integer,
    "cells_file": str,  # or "auto": the default, None
    "coverage": _number,
    "interval_minutes": _integer,
    "snapshot_minutes": _integer,
    "timezone": str,
    "od_smoothing": _number,
    "trip_per_distance": _number,
    "name": str,
    "description": str,
    "strict": bool,
}


def _flag(field: str) -> tuple[str, str | None]:
    """An option's flag and metavar (``--interval``, ``MINUTES``)."""
    extra = CalibrationOptions.model_fields[field].json_schema_extra
    flag, _, metavar = str(extra["flag"]).partition(" ")  # type: ignore[index]
    return flag, metavar or None


def _dest(field: str) -> str:
    return _flag(field)[0].removeprefix("--").replace("-", "_")


def _add_option(parser: Any, field: str) -> None:
    info = CalibrationOptions.model_fields[field]
    flag, metavar = _flag(field)
    shown = field_default(info).replace("`", "")
    text = f"{info.description} (default: {shown})".replace("`", "")
    if OPTION_TYPES[field] is bool:
        parser.add_argument(flag, action="store_true", help=info.description)
        return
    default = None if field == "name" else info.default  # None: the --out file's stem
    parser.add_argument(flag, type=OPTION_TYPES[field], default=default, metavar=metavar, help=text)


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``calibrate`` verb to an argparse subparsers object.

    The verb's parser gets ``handler=run_cli`` as a default: the CLI calls
    ``args.handler(args)``, which returns the exit code and raises ``CalibrationError`` (one
    line) on bad input.
    """
    parser = subparsers.add_parser(
        "calibrate",
        help="estimate a market profile from a city's order and driver logs",
        description="Estimate a profile (.npz) from orders.csv and drivers.csv "
        "(docs/calibration.md): demand per interval, cell and type, the OD matrix, each "
        "platform's mean online fleet and the trip duration per grid step. Writes PROFILE.npz, "
        "PROFILE.summary.json and PROFILE.summary.txt.",
    )
    parser.add_argument("--orders", type=Path, required=True, metavar="FILE", help="orders CSV")
    parser.add_argument("--drivers", type=Path, required=True, metavar="FILE", help="drivers CSV")
    parser.add_argument("--out", type=Path, required=True, metavar="PROFILE", help="output .npz")
    area = parser.add_mutually_exclusive_group()
    for field in OPTION_TYPES:
        _add_option(area if field in ("center", "cells_file") else parser, field)
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true", help="do not print the summary")
    parser.set_defaults(handler=run_cli)
    return parser


def options_from_args(args: argparse.Namespace) -> CalibrationOptions:
    """The ``CalibrationOptions`` of parsed ``calibrate`` flags.

    Raises:
        CalibrationError: a bad option, naming its flag.
    """
    given = {field: getattr(args, _dest(field)) for field in OPTION_TYPES}
    cells = given["cells_file"]
    given["cells_file"] = None if cells in (None, "auto") else Path(cells)
    given["name"] = given["name"] or summary_paths(args.out)[0].name[: -len(".summary.json")]
    return CalibrationOptions(**given)


def run_cli(args: argparse.Namespace) -> int:
    """``marketsim calibrate``: returns 0; raises ``CalibrationError`` on bad input."""
    options = options_from_args(args)
    check_out(args.out, args.force)  # before the long read, so a refusal costs nothing
    result = calibrate(args.orders, args.drivers, options)
    paths = write_outputs(result, args.out, force=args.force)
    if not args.quiet:
        sys.stdout.write(summary_text(result.summary))
    print(f"profile: {paths[0]}")
    print(f"summary: {paths[1]} and {paths[2]}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m marketsim.calibration.cli --orders ... --drivers ... --out ...``."""
    return run_verb("calibrate", add_cli, (CalibrationError,), argv)


if __name__ == "__main__":
    sys.exit(main())
