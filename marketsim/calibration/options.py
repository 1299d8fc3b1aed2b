"""What a calibration is asked for and what it returns: its options, defaults and result.

``CalibrationOptions`` is a model (``marketsim.schema``) and the one place the options' rules
live: ``marketsim calibrate`` turns its flags' text into values (an integer, a number, a
``LAT,LNG`` pair) and leaves every check to the model, so the CLI, the Python API and
``docs/calibration.md``'s table of flags (generated from the model by
``python -m marketsim.lab.docs_tables``) say the same. A bad option is a ``CalibrationError``
naming its flag (``--interval: must divide a day (1440 minutes), got 7``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, ValidationInfo

from marketsim.calibration.logs import CalibrationError, parse_zone
from marketsim.core.profiles import Profile
from marketsim.schema import (
    Config,
    ConfigError,
    Flag,
    Integer,
    Number,
    Rule,
    Text,
    explain,
    rule_type,
    type_name,
)

DEFAULT_RESOLUTION = 6  # the paper's


DEFAULT_COVERAGE = 0.95


DEFAULT_OD_SMOOTHING = 10.0  # pseudo-orders per origin row


DEFAULT_SNAPSHOT_MINUTES = 5  # the paper's driver status records


DEFAULT_TRIP_PER_DISTANCE = 0.7  # Profile's default


MIN_TRIPS = 30  # trips with a usable duration needed to estimate trip_per_distance


MAX_TRIP_SECONDS = 6 * 3600  # longer "trips" are data errors, not rides


MAX_AUTO_CELLS = 2000


THIN_DAY_SHARE = 0.5  # a day with fewer rows than this share of the median day is flagged


def _check_center(value: Any) -> tuple[float, float]:
    pair = isinstance(value, list | tuple) and len(value) == 2
    if pair and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        lat, lng = float(value[0]), float(value[1])
        if -90 <= lat <= 90 and -180 <= lng <= 180:  # False for NaN
            return lat, lng
    shown = tuple(value) if pair else type_name(value)
    raise ConfigError(
        "", f"must be LAT,LNG in degrees (LAT in [-90, 90], LNG in [-180, 180]), got {shown}"
    )


def check_zone(value: Any) -> str:
    """An IANA time zone name (``logs.parse_zone`` reads it)."""
    if not isinstance(value, str):
        raise ConfigError("", f"must be an IANA time zone name, got {type_name(value)}")
    try:
        parse_zone(value)
    except CalibrationError as err:
        raise ConfigError("", str(err)) from None
    return value


def _check_path(value: Any) -> str | Path:
    if isinstance(value, Path) or (isinstance(value, str) and value.strip()):
        return value
    raise ConfigError("", f"must be a file's path, got {type_name(value)}")


LatLng = rule_type(Rule("LAT,LNG", "degrees", _check_center), tuple[float, float], optional=True)
TimeZone = rule_type(Rule("string", "an IANA name", check_zone), str, optional=True)
FilePath = rule_type(Rule("path", "", _check_path), str | Path, optional=True)


class CalibrationOptions(Config):
    """How to calibrate (the flags of ``marketsim calibrate``, each field's ``flag``).

    Build it as a dataclass (``CalibrationOptions(resolution=7, timezone="UTC")``); a bad
    option raises ``CalibrationError`` naming its flag.

    Attributes:
        resolution: H3 resolution of the cells; None = 6, or the resolution of ``cells_file``.
        center: (lat, lng) of the disk's centre, with ``radius``; None = not a disk.
        radius: disk radius in grid steps.
        cells_file: a text file of H3 cells (one per line) to use as the area.
        coverage: share of order origins the ``auto`` area covers, in (0, 1].
        interval_minutes: interval length; divides 1440.
        snapshot_minutes: driver snapshot period; divides ``interval_minutes``.
        timezone: IANA time zone of the intervals; None = each timestamp's own offset (UTC if
            it has none).
        od_smoothing: pseudo-orders per OD row spread by the distance-decay prior (>= 0).
        trip_per_distance: force this value instead of estimating it.
        strict: any bad row is an error.
        name: profile name.
        description: provenance text put before the generated description.
    """

    resolution: Integer(0, 15, optional=True) = Field(
        None,
        description="H3 resolution (6: about 36 km^2 per cell, the paper's; 7: about 5 km^2)",
        json_schema_extra={
            "flag": "--resolution R",
            "shown": f"{DEFAULT_RESOLUTION}, or that of the `--cells` file",
        },
    )
    center: LatLng = Field(
        None,
        description="with `--radius`: the area is the disk of the cell holding (LAT, LNG)",
        json_schema_extra={"flag": "--center LAT,LNG", "shown": "none"},
    )
    radius: Integer(0, optional=True) = Field(
        None,
        description="with `--center`: the disk's radius in grid steps",
        json_schema_extra={"flag": "--radius K", "shown": "none"},
    )
    cells_file: FilePath = Field(
        None,
        description="`auto`: the connected cells around the densest one, holding `--coverage` "
        "of the order origins; or FILE: the H3 cells listed in it, one per line (`#` comments "
        "allowed), whose resolution is then the area's",
        json_schema_extra={"flag": "--cells auto|FILE", "shown": "`auto`"},
    )
    coverage: Number(0, 1, low_open=True) = Field(
        DEFAULT_COVERAGE,
        description="share of order origins an `auto` area covers",
        json_schema_extra={"flag": "--coverage SHARE"},
    )
    interval_minutes: Integer(1, 1440) = Field(
        15,
        description="interval length; must divide 1440",
        json_schema_extra={"flag": "--interval MINUTES"},
    )
    snapshot_minutes: Integer(1, 1440) = Field(
        DEFAULT_SNAPSHOT_MINUTES,
        description="period of the driver snapshots; must divide the interval",
        json_schema_extra={"flag": "--snapshot-minutes M"},
    )
    timezone: TimeZone = Field(
        None,
        description="the time zone of the intervals (`Asia/Shanghai`, `UTC`)",
        json_schema_extra={"flag": "--timezone TZ", "shown": "the timestamps' own offset, or UTC"},
    )
    od_smoothing: Number(0) = Field(
        DEFAULT_OD_SMOOTHING,
        description="pseudo-orders per OD row put on the distance-decay prior",
        json_schema_extra={"flag": "--od-smoothing ALPHA", "shown": f"`{DEFAULT_OD_SMOOTHING:g}`"},
    )
    trip_per_distance: Number(0, optional=True) = Field(
        None,
        description="force the trip duration per grid step, in intervals",
        json_schema_extra={
            "flag": "--trip-per-distance X",
            "shown": f"estimated (from `dropoff_at`, else {DEFAULT_TRIP_PER_DISTANCE})",
        },
    )
    strict: Flag() = Field(
        False, description="any bad row is an error", json_schema_extra={"flag": "--strict"}
    )
    name: Text() = Field(
        "calibrated",
        description="the profile's name",
        json_schema_extra={"flag": "--name NAME", "shown": "the `--out` file's stem"},
    )
    description: Text(empty=True) = Field(
        "",
        description="provenance, kept in the profile before the generated description",
        json_schema_extra={"flag": "--description TEXT", "shown": "none"},
    )

    def __init__(self, **options: Any) -> None:
        try:
            super().__init__(**options)
        except ValidationError as err:
            field, problem = explain(err)
            raise CalibrationError(f"{flag_of(field)}: {problem}") from None

    @classmethod
    def _resolve(cls, opts: Any, info: ValidationInfo, given: Any) -> Any:
        if opts.center is not None and opts.radius is None:
            raise ConfigError("center", "needs --radius K")
        if opts.radius is not None and opts.center is None:
            raise ConfigError("radius", "needs --center LAT,LNG")
        if opts.center is not None and opts.cells_file is not None:
            raise ConfigError("cells_file", "give either --center/--radius or --cells, not both")
        if 1440 % opts.interval_minutes:
            raise ConfigError(
                "interval_minutes",
                f"must divide a day (1440 minutes), got {opts.interval_minutes}",
            )
        if opts.interval_minutes % opts.snapshot_minutes:
            raise ConfigError(
                "snapshot_minutes",
                f"must divide the interval ({opts.interval_minutes}), got {opts.snapshot_minutes}",
            )
        return opts


def flag_of(field: str) -> str:
    """The flag of an option (``interval_minutes`` -> ``--interval``), or ``field`` itself."""
    info = CalibrationOptions.model_fields.get(field)
    extra = info.json_schema_extra if info is not None else None
    if isinstance(extra, dict) and "flag" in extra:
        return str(extra["flag"]).split()[0]
    return field


@dataclass(frozen=True)
class Calibration:
    """The result: the profile and the summary (plain JSON-ready data)."""

    profile: Profile
    summary: dict[str, Any]
