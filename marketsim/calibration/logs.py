"""Order and driver logs: the CSV files ``marketsim calibrate`` reads (docs/calibration.md).

``orders.csv``, one row per order request::

    order_id,created_at,origin_lat,origin_lng,dest_lat,dest_lng,order_type[,dropoff_at]

``created_at`` (and the optional ``dropoff_at``) are ISO 8601 timestamps, with or without a UTC
offset; ``order_type`` is 1 (Discount Express only), 2 (Standard Express only) or 3 (either).

``drivers.csv``, one row per online driver per status snapshot (every five minutes in the
paper's data)::

    driver_id,platform,timestamp,lat,lng

Columns are found by their header name (any order, extra columns ignored); a ``.csv.gz`` file is
read through gzip. Readers stream the file row by row and keep only compact numpy arrays (about
30 bytes per row), so memory grows with the rows kept, never with the text.

Rows that cannot be used are skipped and counted per reason (``REASONS``), with the first few
kept as examples with their line numbers; ``strict=True`` turns the first one into a
``CalibrationError``. Coordinates are indexed at one H3 resolution while reading; keeping the
area and binning time are the calibration's job (``marketsim.calibrate``).
"""

from __future__ import annotations

import array
import csv
import gzip
import io
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import h3.api.basic_int as h3int
import numpy as np

ORDER_COLUMNS = (
    "order_id",
    "created_at",
    "origin_lat",
    "origin_lng",
    "dest_lat",
    "dest_lng",
    "order_type",
)
ORDER_OPTIONAL = ("dropoff_at",)
DRIVER_COLUMNS = ("driver_id", "platform", "timestamp", "lat", "lng")

# Why a row was skipped (or, for bad_dropoff, kept without its duration).
REASONS = {
    "malformed_row": "wrong number of fields",
    "missing_field": "a required field is empty",
    "bad_timestamp": "timestamp is not ISO 8601",
    "bad_coordinates": "coordinates unparsable or out of range",
    "bad_order_type": "order type is not 1, 2 or 3",
    "duplicate_order": "order_id already seen; the first row is kept",
    "bad_dropoff": "dropoff_at unparsable or before created_at; order kept, duration unused",
}
MAX_EXAMPLES = 5
_TYPE_CODES = {"1": 1, "2": 2, "3": 3}
_CLOCK_CACHE = 100_000  # distinct driver timestamps remembered (snapshots repeat them)


class CalibrationError(ValueError):
    """Bad input to ``calibrate`` or ``synth-logs``; ``str(err)`` is one line for the CLI."""


@dataclass
class Issues:
    """Rows of one file that could not be used: counts per reason and the first examples.

    Attributes:
        file: the file's name, as shown in messages.
        strict: raise ``CalibrationError`` at the first issue instead of counting it.
        counts: issues per reason (keys of ``REASONS``).
        examples: the first ``MAX_EXAMPLES`` issues as (line number, reason, detail).
    """

    file: str
    strict: bool = False
    counts: Counter = field(default_factory=Counter)
    examples: list[tuple[int, str, str]] = field(default_factory=list)

    def add(self, line: int, reason: str, detail: str) -> None:
        if self.strict:
            raise CalibrationError(
                f"{self.file} line {line}: {detail} (--strict stops at the first bad row)"
            )
        self.counts[reason] += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append((line, reason, detail))

    @property
    def skipped(self) -> int:
        """Rows skipped (``bad_dropoff`` rows are kept, so they are not counted here)."""
        return sum(n for reason, n in self.counts.items() if reason != "bad_dropoff")

    def to_dict(self) -> dict:
        return {
            "by_reason": {r: int(self.counts[r]) for r in REASONS if self.counts[r]},
            "examples": [{"line": ln, "reason": r, "detail": d} for ln, r, d in self.examples],
        }


@dataclass(frozen=True)
class OrderLog:
    """The usable rows of an orders file, as arrays (one entry per order).

    Attributes:
        day: local calendar day (proleptic Gregorian ordinal, ``date.fromordinal``).
        second: local second of the day, 0 .. 86399.
        origin, dest: H3 cells (as integers) at the reading resolution.
        otype: order type 1, 2 or 3.
        duration: seconds from ``created_at`` to ``dropoff_at``; NaN where unknown.
        rows: data rows in the file (excluding the header and blank lines).
        has_dropoff: whether the file has a ``dropoff_at`` column.
        issues: the rows skipped.
    """

    day: np.ndarray
    second: np.ndarray
    origin: np.ndarray
    dest: np.ndarray
    otype: np.ndarray
    duration: np.ndarray
    rows: int
    has_dropoff: bool
    issues: Issues

    def __len__(self) -> int:
        return len(self.day)


@dataclass(frozen=True)
class DriverLog:
    """The usable rows of a drivers file, as arrays (one entry per snapshot row).

    Attributes:
        day, second: local calendar day and second of the day, as in ``OrderLog``.
        platform: index into ``platforms``.
        driver: index of the driver id (ids are numbered in order of appearance).
        cell: H3 cell (as an integer) of the driver's position.
        platforms: platform names as they appear in the file, in order of appearance.
        n_drivers: distinct driver ids.
        rows: data rows in the file.
        issues: the rows skipped.
    """

    day: np.ndarray
    second: np.ndarray
    platform: np.ndarray
    driver: np.ndarray
    cell: np.ndarray
    platforms: tuple[str, ...]
    n_drivers: int
    rows: int
    issues: Issues

    def __len__(self) -> int:
        return len(self.day)


Clock = Callable[[str], int]


def make_clock(zone: ZoneInfo | None) -> Clock:
    """A parser of ISO 8601 timestamps into local seconds: ``day * 86400 + second``, with
    ``day`` the local calendar day's ordinal (``date.toordinal``) and ``second`` the local
    second of the day (``split_stamps`` splits them).

    With ``zone``, a timestamp carrying a UTC offset is converted to that zone; one without an
    offset is taken as wall-clock time there already. Without ``zone`` every timestamp is taken
    as written: its own offset, or UTC when it has none. Raises ``ValueError`` on bad text.
    """
    parse = datetime.fromisoformat

    if zone is None:

        def clock(text: str) -> int:
            dt = parse(text)
            return dt.toordinal() * 86400 + dt.hour * 3600 + dt.minute * 60 + dt.second

    else:

        def clock(text: str) -> int:
            dt = parse(text)
            if dt.tzinfo is not None:
                dt = dt.astimezone(zone)
            return dt.toordinal() * 86400 + dt.hour * 3600 + dt.minute * 60 + dt.second

    return clock


def split_stamps(stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(day ordinal, second of the day) as int32 arrays from ``make_clock`` values."""
    stamps = np.asarray(stamps, dtype=np.int64)
    return (stamps // 86400).astype(np.int32), (stamps % 86400).astype(np.int32)


def parse_zone(name: str) -> ZoneInfo:
    """The ``zoneinfo`` time zone of an IANA name (``Asia/Shanghai``, ``UTC``)."""
    try:
        return ZoneInfo(name)
    except (ValueError, OSError, KeyError):  # ZoneInfoNotFoundError is a KeyError
        raise CalibrationError(
            f"unknown time zone {name!r} (use an IANA name such as Asia/Shanghai or UTC)"
        ) from None


@contextmanager
def _open_csv(path: Path) -> Iterator[io.TextIOBase]:
    try:
        if path.name.endswith(".gz"):
            handle = gzip.open(path, "rt", encoding="utf-8-sig", newline="")
        else:
            handle = open(path, encoding="utf-8-sig", newline="")  # noqa: SIM115
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise CalibrationError(f"{path}: is a folder, not a CSV file") from None
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        yield handle
    except (UnicodeDecodeError, gzip.BadGzipFile, EOFError, csv.Error) as err:
        raise CalibrationError(f"{path}: not a readable CSV file ({err})") from None
    finally:
        handle.close()


def _header(
    reader: Iterator[list[str]], path: Path, required: tuple[str, ...], optional: tuple[str, ...]
) -> dict[str, int]:
    """Column positions by name; a missing column is an error whatever ``strict`` says."""
    for row in reader:
        if any(cell.strip() for cell in row):
            names = [cell.strip().lower() for cell in row]
            break
    else:
        raise CalibrationError(f"{path}: empty file (expected a header: {','.join(required)})")
    duplicated = sorted({n for n in names if n and names.count(n) > 1})
    if duplicated:
        raise CalibrationError(f"{path}: duplicated column(s) {', '.join(duplicated)}")
    missing = [c for c in required if c not in names]
    if missing:
        raise CalibrationError(
            f"{path}: missing column(s) {', '.join(missing)}; found {','.join(names)} "
            f"(expected {','.join(required)})"
        )
    return {c: names.index(c) for c in (*required, *optional) if c in names}


def _blank(row: list[str]) -> bool:
    return not any(cell.strip() for cell in row)


def read_orders(
    path: str | Path, resolution: int, zone: ZoneInfo | None = None, *, strict: bool = False
) -> OrderLog:
    """Read an orders file, indexing origins and destinations at ``resolution``.

    Raises:
        CalibrationError: unreadable file, missing columns, or (``strict``) any bad row.
    """
    path = Path(path)
    issues = Issues(path.name, strict)
    clock = make_clock(zone)
    to_cell = h3int.latlng_to_cell
    stamp, origin, dest = array.array("q"), array.array("q"), array.array("q")
    otype, duration = array.array("b"), array.array("d")
    add_stamp, add_origin, add_dest = stamp.append, origin.append, dest.append
    add_type, add_duration = otype.append, duration.append
    seen: set[str] = set()
    rows = 0
    with _open_csv(path) as handle:
        reader = csv.reader(handle, skipinitialspace=True)
        col = _header(reader, path, ORDER_COLUMNS, ORDER_OPTIONAL)
        width = max(col[c] for c in ORDER_COLUMNS) + 1  # dropoff_at may be cut off
        i_id, i_ts, i_olat, i_olng, i_dlat, i_dlng, i_type = (col[c] for c in ORDER_COLUMNS)
        i_drop = col.get("dropoff_at")
        nan = float("nan")
        for row in reader:
            if len(row) < width:
                if _blank(row):
                    continue
                rows += 1
                issues.add(reader.line_num, "malformed_row", f"{len(row)} fields, expected {width}")
                continue
            rows += 1
            oid = row[i_id].strip()
            ts = row[i_ts].strip()
            kind = row[i_type].strip()
            fields = (oid, ts, row[i_olat], row[i_olng], row[i_dlat], row[i_dlng], kind)
            if not all(fields):
                empty = ORDER_COLUMNS[[bool(f.strip()) for f in fields].index(False)]
                issues.add(reader.line_num, "missing_field", f"empty {empty}")
                continue
            try:
                created = clock(ts)
            except ValueError:
                issues.add(reader.line_num, "bad_timestamp", f"created_at {ts!r} is not ISO 8601")
                continue
            try:
                olat, olng = float(fields[2]), float(fields[3])
                dlat, dlng = float(fields[4]), float(fields[5])
            except ValueError:
                text = ",".join(f.strip() for f in fields[2:6])
                issues.add(reader.line_num, "bad_coordinates", f"coordinates {text!r} unparsable")
                continue
            if not (  # NaN fails these comparisons too
                -90.0 <= olat <= 90.0
                and -180.0 <= olng <= 180.0
                and -90.0 <= dlat <= 90.0
                and -180.0 <= dlng <= 180.0
            ):
                text = f"{olat},{olng},{dlat},{dlng}"
                issues.add(
                    reader.line_num,
                    "bad_coordinates",
                    f"coordinates {text} out of range (lat in [-90, 90], lng in [-180, 180])",
                )
                continue
            t = _TYPE_CODES.get(kind)
            if t is None:
                issues.add(reader.line_num, "bad_order_type", f"order_type {kind!r} not 1, 2 or 3")
                continue
            if oid in seen:
                issues.add(reader.line_num, "duplicate_order", f"order_id {oid!r} seen before")
                continue
            seen.add(oid)
            trip = nan
            if i_drop is not None and i_drop < len(row):
                drop = row[i_drop].strip()
                if drop:
                    try:
                        trip = float(clock(drop) - created)
                    except ValueError:
                        trip = -1.0
                    if trip < 0:
                        issues.add(
                            reader.line_num,
                            "bad_dropoff",
                            f"dropoff_at {drop!r} unparsable or before created_at",
                        )
                        trip = nan
            add_stamp(created)
            add_origin(to_cell(olat, olng, resolution))
            add_dest(to_cell(dlat, dlng, resolution))
            add_type(t)
            add_duration(trip)
    day, second = split_stamps(np.frombuffer(stamp, dtype=np.int64))
    return OrderLog(
        day=day,
        second=second,
        origin=np.frombuffer(origin, dtype=np.int64),
        dest=np.frombuffer(dest, dtype=np.int64),
        otype=np.frombuffer(otype, dtype=np.int8),
        duration=np.frombuffer(duration, dtype=np.float64),
        rows=rows,
        has_dropoff=i_drop is not None,
        issues=issues,
    )


def read_drivers(
    path: str | Path, resolution: int, zone: ZoneInfo | None = None, *, strict: bool = False
) -> DriverLog:
    """Read a drivers file, indexing positions at ``resolution``.

    Raises:
        CalibrationError: unreadable file, missing columns, or (``strict``) any bad row.
    """
    path = Path(path)
    issues = Issues(path.name, strict)
    clock = make_clock(zone)
    to_cell = h3int.latlng_to_cell
    # Per row only three integers are kept: the timestamp's, the (platform, driver) pair's and
    # the cell. Snapshots repeat their timestamps and drivers, so both tables stay small.
    stamp, pair, cell = array.array("i"), array.array("i"), array.array("q")
    add_stamp, add_pair, add_cell = stamp.append, pair.append, cell.append
    stamps: dict[str, int | None] = {}
    stamp_value = array.array("q")
    pairs: dict[str, int] = {}
    pair_platform, pair_driver = array.array("h"), array.array("i")
    platforms: dict[str, int] = {}
    drivers: dict[str, int] = {}
    rows = 0
    with _open_csv(path) as handle:
        reader = csv.reader(handle, skipinitialspace=True)
        col = _header(reader, path, DRIVER_COLUMNS, ())
        width = max(col.values()) + 1
        i_id, i_platform, i_ts, i_lat, i_lng = (col[c] for c in DRIVER_COLUMNS)
        for row in reader:
            rows += 1
            if len(row) < width:
                if _blank(row):
                    rows -= 1
                    continue
                issues.add(reader.line_num, "malformed_row", f"{len(row)} fields, expected {width}")
                continue
            did = row[i_id].strip()
            name = row[i_platform].strip()
            ts = row[i_ts].strip()
            la, ln = row[i_lat], row[i_lng]
            if not (did and name and ts and la.strip() and ln.strip()):
                fields = (did, name, ts, la.strip(), ln.strip())
                empty = DRIVER_COLUMNS[[bool(f) for f in fields].index(False)]
                issues.add(reader.line_num, "missing_field", f"empty {empty}")
                continue
            when = stamps.get(ts, -1)
            if when == -1:  # a new timestamp
                try:
                    stamp_value.append(clock(ts))
                    when = len(stamp_value) - 1
                except ValueError:
                    when = None
                if len(stamps) >= _CLOCK_CACHE:  # jittered timestamps: forget, do not grow
                    stamps.clear()
                stamps[ts] = when
            if when is None:
                issues.add(reader.line_num, "bad_timestamp", f"timestamp {ts!r} is not ISO 8601")
                continue
            try:
                lat = float(la)
                lng = float(ln)
            except ValueError:
                text = f"{la.strip()},{ln.strip()}"
                issues.add(reader.line_num, "bad_coordinates", f"coordinates {text!r} unparsable")
                continue
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lng <= 180.0):  # NaN fails too
                issues.add(
                    reader.line_num,
                    "bad_coordinates",
                    f"coordinates {lat},{lng} out of range (lat in [-90, 90], lng in [-180, 180])",
                )
                continue
            key = name + "\x1f" + did
            k = pairs.get(key)
            if k is None:
                k = pairs[key] = len(pairs)
                p = platforms.setdefault(name, len(platforms))
                pair_platform.append(p)
                pair_driver.append(drivers.setdefault(did, len(drivers)))
            add_stamp(when)
            add_pair(k)
            add_cell(to_cell(lat, lng, resolution))
    day, second = split_stamps(np.frombuffer(stamp_value, dtype=np.int64))
    stamp_index = np.frombuffer(stamp, dtype=np.int32)
    pair_index = np.frombuffer(pair, dtype=np.int32)
    return DriverLog(
        day=day[stamp_index],
        second=second[stamp_index],
        platform=np.frombuffer(pair_platform, dtype=np.int16)[pair_index],
        driver=np.frombuffer(pair_driver, dtype=np.int32)[pair_index],
        cell=np.frombuffer(cell, dtype=np.int64),
        platforms=tuple(platforms),
        n_drivers=len(drivers),
        rows=rows,
        issues=issues,
    )
