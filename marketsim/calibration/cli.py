"""``marketsim calibrate`` on the command line: its flags, and running a verb on its own
(``python -m marketsim.calibration.cli``)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from marketsim.calibration.logs import (
    CalibrationError,
    parse_zone,
)
from marketsim.calibration.options import (
    DEFAULT_COVERAGE,
    DEFAULT_OD_SMOOTHING,
    DEFAULT_RESOLUTION,
    DEFAULT_SNAPSHOT_MINUTES,
    CalibrationOptions,
)
from marketsim.calibration.run import calibrate
from marketsim.calibration.summary import check_out, summary_paths, summary_text, write_outputs
from marketsim.lab.cliargs import integer, run_verb


def _interval(text: str) -> int:
    value = integer(1, 1440)(text)
    if 1440 % value:
        raise argparse.ArgumentTypeError(f"must divide a day (1440 minutes), got {text!r}")
    return value


def _latlng(text: str) -> tuple[float, float]:
    try:
        lat, lng = (float(x) for x in text.split(","))
    except ValueError:
        lat = lng = math.nan
    if not (-90 <= lat <= 90 and -180 <= lng <= 180):
        raise argparse.ArgumentTypeError(f"must be LAT,LNG in degrees, got {text!r}")
    return lat, lng


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1], got {text!r}")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


def _zone_name(text: str) -> str:
    try:
        parse_zone(text)
    except CalibrationError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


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
    parser.add_argument(
        "--resolution",
        type=integer(0, 15),
        metavar="R",
        help=f"H3 resolution (default {DEFAULT_RESOLUTION}, or that of the --cells file)",
    )
    area = parser.add_mutually_exclusive_group()
    area.add_argument(
        "--center", type=_latlng, metavar="LAT,LNG", help="centre of a disk area (with --radius)"
    )
    area.add_argument(
        "--cells",
        metavar="auto|FILE",
        help="'auto' (default): the connected cells around the densest one holding --coverage "
        "of the order origins; or a file of H3 cells, one per line",
    )
    parser.add_argument(
        "--radius", type=integer(0), metavar="K", help="disk radius in grid steps (with --center)"
    )
    parser.add_argument(
        "--coverage",
        type=_share,
        default=DEFAULT_COVERAGE,
        metavar="SHARE",
        help=f"share of order origins an auto area covers (default {DEFAULT_COVERAGE})",
    )
    parser.add_argument(
        "--interval", type=_interval, default=15, metavar="MINUTES", help="interval (default 15)"
    )
    parser.add_argument(
        "--snapshot-minutes",
        type=integer(1, 1440),
        default=DEFAULT_SNAPSHOT_MINUTES,
        metavar="M",
        help=f"period of the driver snapshots (default {DEFAULT_SNAPSHOT_MINUTES})",
    )
    parser.add_argument(
        "--timezone",
        type=_zone_name,
        metavar="TZ",
        help="IANA time zone of the intervals (default: each timestamp's own offset, or UTC)",
    )
    parser.add_argument(
        "--od-smoothing",
        type=_non_negative,
        default=DEFAULT_OD_SMOOTHING,
        metavar="ALPHA",
        help=f"pseudo-orders per OD row toward the distance-decay prior "
        f"(default {DEFAULT_OD_SMOOTHING:g})",
    )
    parser.add_argument(
        "--trip-per-distance",
        type=_non_negative,
        metavar="X",
        help="intervals of driving per grid step (default: estimated from dropoff_at, else 0.7)",
    )
    parser.add_argument("--name", metavar="NAME", help="profile name (default: the file stem)")
    parser.add_argument(
        "--description", default="", metavar="TEXT", help="provenance, kept in the profile"
    )
    parser.add_argument("--strict", action="store_true", help="any bad row is an error")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true", help="do not print the summary")
    parser.set_defaults(handler=run_cli)
    return parser


def options_from_args(args: argparse.Namespace) -> CalibrationOptions:
    """The ``CalibrationOptions`` of parsed ``calibrate`` flags."""
    if args.radius is not None and args.center is None:
        raise CalibrationError("argument --radius: needs --center LAT,LNG")
    if args.center is not None and args.radius is None:
        raise CalibrationError("argument --center: needs --radius K")
    cells = None if args.cells in (None, "auto") else Path(args.cells)  # None: auto
    name = args.name or summary_paths(args.out)[0].name[: -len(".summary.json")]
    return CalibrationOptions(
        resolution=args.resolution,
        center=args.center,
        radius=args.radius,
        cells_file=cells,
        coverage=args.coverage,
        interval_minutes=args.interval,
        snapshot_minutes=args.snapshot_minutes,
        timezone=args.timezone,
        od_smoothing=args.od_smoothing,
        trip_per_distance=args.trip_per_distance,
        strict=args.strict,
        name=name,
        description=args.description,
    )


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
