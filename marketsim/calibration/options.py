"""What a calibration is asked for and what it returns: its options, defaults and result."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marketsim.calibration.logs import (
    CalibrationError,
)
from marketsim.core.profiles import Profile

DEFAULT_RESOLUTION = 6  # the paper's


DEFAULT_COVERAGE = 0.95


DEFAULT_OD_SMOOTHING = 10.0  # pseudo-orders per origin row


DEFAULT_SNAPSHOT_MINUTES = 5  # the paper's driver status records


DEFAULT_TRIP_PER_DISTANCE = 0.7  # Profile's default


MIN_TRIPS = 30  # trips with a usable duration needed to estimate trip_per_distance


MAX_TRIP_SECONDS = 6 * 3600  # longer "trips" are data errors, not rides


MAX_AUTO_CELLS = 2000


THIN_DAY_SHARE = 0.5  # a day with fewer rows than this share of the median day is flagged


@dataclass(frozen=True)
class CalibrationOptions:
    """How to calibrate (the flags of ``marketsim calibrate``).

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

    resolution: int | None = None
    center: tuple[float, float] | None = None
    radius: int | None = None
    cells_file: str | Path | None = None
    coverage: float = DEFAULT_COVERAGE
    interval_minutes: int = 15
    snapshot_minutes: int = DEFAULT_SNAPSHOT_MINUTES
    timezone: str | None = None
    od_smoothing: float = DEFAULT_OD_SMOOTHING
    trip_per_distance: float | None = None
    strict: bool = False
    name: str = "calibrated"
    description: str = ""

    def __post_init__(self) -> None:
        if (self.center is None) != (self.radius is None):
            raise CalibrationError("--center and --radius go together")
        if self.center is not None and self.cells_file is not None:
            raise CalibrationError("give either --center/--radius or --cells, not both")
        if self.resolution is not None and not 0 <= self.resolution <= 15:
            raise CalibrationError(f"--resolution must lie in [0, 15], got {self.resolution}")
        if self.radius is not None and self.radius < 0:
            raise CalibrationError(f"--radius must be >= 0, got {self.radius}")
        if not 0 < self.coverage <= 1:
            raise CalibrationError(f"--coverage must lie in (0, 1], got {self.coverage}")
        if self.interval_minutes < 1 or 1440 % self.interval_minutes:
            raise CalibrationError(
                f"--interval must divide a day (1440 minutes), got {self.interval_minutes}"
            )
        if self.snapshot_minutes < 1 or self.interval_minutes % self.snapshot_minutes:
            raise CalibrationError(
                f"--snapshot-minutes must divide the interval ({self.interval_minutes}), "
                f"got {self.snapshot_minutes}"
            )
        if not self.od_smoothing >= 0:
            raise CalibrationError(f"--od-smoothing must be >= 0, got {self.od_smoothing}")
        if self.trip_per_distance is not None and not self.trip_per_distance >= 0:
            raise CalibrationError(
                f"--trip-per-distance must be >= 0, got {self.trip_per_distance}"
            )


@dataclass(frozen=True)
class Calibration:
    """The result: the profile and the summary (plain JSON-ready data)."""

    profile: Profile
    summary: dict[str, Any]
