"""Calibrate a market profile from a city's own order and driver logs (``marketsim calibrate``).

The estimators follow the paper's section 6.2; ``docs/calibration.md`` is the user's guide and
states every choice made here:

- **Area.** Points are indexed with H3 at one resolution. The area is a disk (``--center
  LAT,LNG --radius K``), a file of H3 cells, or ``auto``: grown from the cell holding the most
  order origins by adding, at each step, the adjacent cell holding the most origins, until the
  set covers ``coverage`` (95%) of the valid orders' origins; holes are then filled. Orders
  whose origin lies outside the area and driver snapshots outside it are dropped and counted.
- **Time.** Intervals of the day in local time (``--timezone``, default: each timestamp's own
  offset, or UTC when it has none); ``t = second_of_day // (interval_minutes * 60)``.
- **Demand.** ``d[t, i, j]`` = orders of type j with origin in cell i created in interval t,
  summed over the days and divided by the number of days on which the orders file has any
  valid row: a day with no data is not a day with no demand.
- **OD.** One matrix for the whole day (pooled over intervals): each origin's destination
  counts plus ``od_smoothing`` pseudo-orders spread by a distance-decay prior, the pooled
  per-cell probability of a trip of each grid distance. Orders whose destination lies outside
  the area count for demand but not for the OD.
- **Supply.** Snapshots are binned into slots of ``snapshot_minutes``; for each slot, distinct
  drivers per platform are counted; ``n[m, t]`` is their mean over the slots of interval t that
  hold any snapshot, averaged over the days with driver data. The simulator turns ``n[m, t]``
  into its online rate and offline probability itself (``marketsim.core.fleet``, the paper's
  equations for lambda^s(t) and p(t)).
- **Trips.** With a ``dropoff_at`` column, ``trip_per_distance`` is the least-squares slope
  through the origin of trip duration (in intervals) on grid distance, over trips of distance
  >= 1 inside the area; otherwise the default 0.7 is kept and the summary says so.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path
from typing import Any, NoReturn

import h3
import numpy as np

from marketsim.core.fleet import offline_probability
from marketsim.core.grid import HexGrid
from marketsim.core.profiles import N_TYPES, Profile, ProfileError, save
from marketsim.logs import (
    REASONS,
    CalibrationError,
    DriverLog,
    OrderLog,
    parse_zone,
    read_drivers,
    read_orders,
)

__all__ = [
    "Area",
    "Calibration",
    "CalibrationError",
    "CalibrationOptions",
    "add_cli",
    "calibrate",
    "estimate_demand",
    "estimate_od",
    "estimate_supply",
    "estimate_trip_per_distance",
    "select_area",
    "summary_text",
    "write_outputs",
]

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
class Area:
    """The cells kept. Attributes: cells (H3 ids), center (ring 0, or None: the most central
    cell), resolution, method (``disk``, ``auto`` or ``file``), detail (for the summary)."""

    cells: tuple[str, ...]
    center: str | None
    resolution: int
    method: str
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Calibration:
    """The result: the profile and the summary (plain JSON-ready data)."""

    profile: Profile
    summary: dict[str, Any]


# --------------------------------------------------------------------------- area


def select_area(options: CalibrationOptions, order_origins: np.ndarray, resolution: int) -> Area:
    """The area of ``options``; ``order_origins`` (H3 integers) feed ``auto``."""
    if options.center is not None:
        lat, lng = options.center
        center = h3.latlng_to_cell(lat, lng, resolution)
        cells = tuple(h3.grid_disk(center, int(options.radius or 0)))
        return Area(cells, center, resolution, "disk", {"radius": options.radius})
    if options.cells_file is not None:
        cells = read_cells_file(options.cells_file)
        return Area(cells, None, resolution, "file", {"file": str(options.cells_file)})
    return auto_area(order_origins, options.coverage, resolution)


def read_cells_file(path: str | Path) -> tuple[str, ...]:
    """H3 cells listed one per line (blank lines and ``#`` comments ignored), deduplicated."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read the cells file ({err.strerror})") from None
    cells: dict[str, None] = {}
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if not h3.is_valid_cell(text):
            raise CalibrationError(f"{path} line {number}: {text!r} is not an H3 cell")
        cells[text] = None
    if not cells:
        raise CalibrationError(f"{path}: no H3 cell listed")
    resolutions = {h3.get_resolution(c) for c in cells}
    if len(resolutions) > 1:
        raise CalibrationError(f"{path}: cells of several resolutions {sorted(resolutions)}")
    return tuple(cells)


def auto_area(origins: np.ndarray, coverage: float, resolution: int) -> Area:
    """The connected set grown greedily from the densest cell until it covers ``coverage`` of
    ``origins`` (H3 integers), holes filled.

    At each step the cell adjacent to the set that holds the most origins joins (ties: the
    smaller H3 id). When no adjacent cell holds any, the shortest grid path to the nearest cell
    that does joins, so the set stays connected.
    """
    if origins.size == 0:
        raise CalibrationError("no valid order to choose the area from (--cells auto)")
    ids, counts = np.unique(origins, return_counts=True)
    count = {h3.int_to_str(int(c)): int(n) for c, n in zip(ids, counts, strict=True)}
    target = coverage * float(counts.sum())
    start = min(count, key=lambda c: (-count[c], c))
    area: set[str] = set()
    covered = 0
    heap: list[tuple[int, str]] = []
    pushed = {start}
    bridged = 0

    def join(cell: str) -> None:
        nonlocal covered
        area.add(cell)
        covered += count.get(cell, 0)
        for nb in h3.grid_disk(cell, 1):
            if nb not in pushed:
                pushed.add(nb)
                heapq.heappush(heap, (-count.get(nb, 0), nb))

    join(start)
    while covered < target - 1e-9:
        if len(area) > MAX_AUTO_CELLS:
            raise CalibrationError(
                f"--cells auto needs more than {MAX_AUTO_CELLS} cells to cover "
                f"{coverage:.0%} of the order origins; lower --coverage or give --center/--radius"
            )
        while heap and heap[0][1] in area:
            heapq.heappop(heap)
        if heap and heap[0][0] < 0:
            join(heapq.heappop(heap)[1])
            continue
        path = _bridge(area, count)
        for cell in path:
            if cell not in area:
                join(cell)
                bridged += 1
    holes = _holes(area)
    area |= holes
    share = sum(count.get(c, 0) for c in area) / float(counts.sum())
    detail = {
        "coverage_target": coverage,
        "densest_cell": start,
        "bridge_cells": bridged,
        "holes_filled": len(holes),
        "origins_covered": round(share, 6),
    }
    return Area(tuple(sorted(area)), None, resolution, "auto", detail)


def _bridge(area: set[str], count: dict[str, int]) -> list[str]:
    """The grid path from the area to the nearest cell holding data (rare: data in islands)."""
    boundary = [c for c in area if any(nb not in area for nb in h3.grid_disk(c, 1))]
    best: tuple[int, int, str, str] | None = None
    for cell, n in count.items():
        if n == 0 or cell in area:
            continue
        for a in boundary:
            try:
                d = h3.grid_distance(a, cell)
            except h3.H3BaseException:  # too far apart for H3's local coordinates
                continue
            key = (d, -n, cell, a)
            if best is None or key < best:
                best = key
    if best is None:
        raise CalibrationError(
            "--cells auto cannot connect the order origins into one area; give --center/--radius"
        )
    return list(h3.grid_path_cells(best[3], best[2]))


def _holes(area: set[str]) -> set[str]:
    """Cells enclosed by ``area`` (not reachable from outside without crossing it)."""
    center = min(area)
    try:
        radius = max(h3.grid_distance(center, c) for c in area) + 1
    except h3.H3BaseException:  # an area across an icosahedron's distortions: leave it as is
        return set()
    disk = set(h3.grid_disk(center, radius))
    outside = disk - area
    rim = outside - set(h3.grid_disk(center, radius - 1))
    reached = set(rim)
    stack = list(rim)
    while stack:
        for nb in h3.grid_disk(stack.pop(), 1):
            if nb in outside and nb not in reached:
                reached.add(nb)
                stack.append(nb)
    return outside - reached


def cell_index(grid: HexGrid, cells: np.ndarray) -> np.ndarray:
    """Action-order index of each H3 integer in ``cells``; -1 outside the grid."""
    ids = np.array([h3.str_to_int(c) for c in grid.cells], dtype=np.int64)
    sorter = np.argsort(ids)
    ordered = ids[sorter]
    pos = np.minimum(np.searchsorted(ordered, cells), len(ordered) - 1)
    return np.where(ordered[pos] == cells, sorter[pos], -1)


# --------------------------------------------------------------------------- estimators


def estimate_demand(
    interval: np.ndarray,
    origin: np.ndarray,
    otype: np.ndarray,
    n_cells: int,
    n_intervals: int,
    n_days: int,
) -> np.ndarray:
    """d[t, i, j]: mean arrivals per interval, cell and type over ``n_days`` (section 6.2).

    Args:
        interval, origin, otype: per order inside the area: interval of the day, origin cell
            index, type 1..3.
    """
    key = (interval.astype(np.int64) * n_cells + origin) * N_TYPES + (otype.astype(np.int64) - 1)
    counts = np.bincount(key, minlength=n_intervals * n_cells * N_TYPES)
    return counts.reshape(n_intervals, n_cells, N_TYPES) / float(max(n_days, 1))


def distance_prior(counts: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Rows ``prior[i, k]`` proportional to h(distance[i, k]), h pooled over all origins.

    h(d) = trips of grid distance d / sum over origins of (origin's trips x cells at distance d
    from it): the probability that a trip goes to one given cell at distance d. Without any
    trip, h(d) = exp(-d).
    """
    n = distance.shape[0]
    flat = distance.reshape(-1)
    size = int(distance.max()) + 1
    trips = np.bincount(flat, weights=counts.reshape(-1), minlength=size)
    chances = np.bincount(flat, weights=np.repeat(counts.sum(axis=1), n), minlength=size)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(chances > 0, trips / chances, 0.0)
    if not h.any():
        h = np.exp(-np.arange(size, dtype=np.float64))
    prior = h[distance]
    total = prior.sum(axis=1, keepdims=True)
    return np.where(total > 0, prior / np.where(total > 0, total, 1.0), 1.0 / n)


def estimate_od(
    origin: np.ndarray, dest: np.ndarray, distance: np.ndarray, smoothing: float
) -> tuple[np.ndarray, np.ndarray]:
    """The (n, n) OD matrix: counts plus ``smoothing`` pseudo-orders per row spread by
    ``distance_prior``; rows sum to 1. Returns (od, counts)."""
    n = distance.shape[0]
    counts = np.bincount(origin * n + dest, minlength=n * n).reshape(n, n).astype(np.float64)
    prior = distance_prior(counts, distance)
    row = counts.sum(axis=1, keepdims=True)
    weight = row + smoothing
    od = np.where(weight > 0, (counts + smoothing * prior) / np.where(weight > 0, weight, 1), prior)
    return od / od.sum(axis=1, keepdims=True), counts


def estimate_supply(
    log: DriverLog,
    inside: np.ndarray,
    platform_order: np.ndarray,
    interval_minutes: int,
    snapshot_minutes: int,
) -> tuple[np.ndarray, dict[str, Any]]:
    """n[m, t]: distinct drivers per platform and snapshot slot, averaged over the slots of
    interval t holding any snapshot (inside the area or not), then over the days with driver
    data. Intervals with no snapshot on any day are interpolated (circularly).

    Args:
        log: the drivers file.
        inside: per row, whether the position lies in the area.
        platform_order: ``platform_order[k]`` is the profile index of ``log.platforms[k]``.

    Returns:
        supply (n_platforms, T) and details for the summary.
    """
    n_platforms = len(platform_order)
    n_intervals = 1440 // interval_minutes
    per_interval = interval_minutes // snapshot_minutes
    per_day = n_intervals * per_interval
    days, day_index = np.unique(log.day, return_inverse=True)
    slot = day_index.astype(np.int64) * per_day + log.second // (snapshot_minutes * 60)
    present = np.zeros(len(days) * per_day, dtype=bool)
    present[slot] = True
    n_drivers = max(log.n_drivers, 1)
    platform = platform_order[log.platform[inside]]
    key = (slot[inside] * n_platforms + platform) * n_drivers + log.driver[inside]
    seen = np.unique(key) // n_drivers  # one entry per distinct (slot, platform, driver)
    counts = np.bincount(seen, minlength=len(present) * n_platforms).astype(np.float64)
    counts = counts.reshape(len(days), n_intervals, per_interval, n_platforms).sum(axis=2)
    slots = present.reshape(len(days), n_intervals, per_interval).sum(axis=2)  # (D, T)
    observed = slots > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        daily = counts / slots[:, :, None]  # (D, T, P), NaN where no snapshot
    days_seen = observed.sum(axis=0)  # (T,)
    mean = np.where(observed[:, :, None], daily, 0.0).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = mean / days_seen[:, None]
    missing = days_seen == 0
    if missing.any() and not missing.all():
        known = np.flatnonzero(~missing)
        t = np.arange(n_intervals)
        for m in range(n_platforms):
            mean[missing, m] = np.interp(t[missing], known, mean[known, m], period=n_intervals)
    stamps = np.unique(day_index.astype(np.int64) * 86400 + log.second)
    gaps = np.diff(stamps)
    gaps = gaps[gaps < 3600]  # gaps between snapshots, not between days
    detail = {
        "days": len(days),
        "intervals_without_snapshots": int(missing.sum()),
        "observed_snapshot_seconds": float(np.median(gaps)) if gaps.size else None,
    }
    return mean.T, detail


def estimate_trip_per_distance(
    duration: np.ndarray, distance: np.ndarray, interval_minutes: int
) -> tuple[float | None, int]:
    """Least-squares slope through the origin of duration (intervals) on grid distance.

    Uses trips of distance >= 1 with a duration in (0, 6 h]; None if fewer than ``MIN_TRIPS``.
    Returns (slope or None, trips used).
    """
    ok = np.isfinite(duration) & (duration > 0) & (duration <= MAX_TRIP_SECONDS) & (distance >= 1)
    used = int(ok.sum())
    if used < MIN_TRIPS:
        return None, used
    tau = duration[ok] / (interval_minutes * 60.0)
    d = distance[ok].astype(np.float64)
    return float((tau * d).sum() / (d * d).sum()), used


# --------------------------------------------------------------------------- the whole run


def platform_names(raw: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """Profile names of the platforms in a drivers file, and each raw name's profile index.

    A name that is already a simple identifier is kept (``didi``, ``platform_1``); a number
    ``k`` becomes ``platform_k`` (so YAML keys stay strings); anything else is slugged. The
    profile orders platforms by name, numbers within names compared as numbers.
    """
    names = []
    for text in raw:
        if re.fullmatch(r"[A-Za-z][A-Za-z0-9_.-]*", text):
            names.append(text)
        else:
            slug = re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")
            names.append(f"platform_{slug}" if slug else "platform")
    if len(set(names)) != len(names):
        clash = sorted({n for n in names if names.count(n) > 1})
        raise CalibrationError(
            f"platform names {sorted(raw)} map to the same profile name(s) {clash}; rename them"
        )

    def natural(name: str) -> list[Any]:
        return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]

    ordered = sorted(names, key=natural)
    position = {n: k for k, n in enumerate(ordered)}
    return ordered, np.array([position[n] for n in names], dtype=np.int64)


def calibrate(
    orders: str | Path, drivers: str | Path, options: CalibrationOptions | None = None
) -> Calibration:
    """Estimate a profile from an orders file and a drivers file (docs/calibration.md).

    Raises:
        CalibrationError: unreadable files, missing columns, no usable data, or (``strict``)
            any bad row.
    """
    opts = options or CalibrationOptions()
    zone = parse_zone(opts.timezone) if opts.timezone else None
    resolution = opts.resolution
    if opts.cells_file is not None:
        file_res = h3.get_resolution(read_cells_file(opts.cells_file)[0])
        if resolution is not None and resolution != file_res:
            raise CalibrationError(
                f"--resolution {resolution} differs from the resolution {file_res} of the cells "
                f"in {opts.cells_file}"
            )
        resolution = file_res
    if resolution is None:
        resolution = DEFAULT_RESOLUTION

    order_log = read_orders(orders, resolution, zone, strict=opts.strict)
    driver_log = read_drivers(drivers, resolution, zone, strict=opts.strict)
    if len(order_log) == 0:
        raise CalibrationError(f"{orders}: no usable order row ({_skipped(order_log.issues)})")
    if len(driver_log) == 0:
        raise CalibrationError(f"{drivers}: no usable driver row ({_skipped(driver_log.issues)})")

    area = select_area(opts, order_log.origin, resolution)
    grid = HexGrid.from_cells(area.cells, center=area.center)
    n = grid.n_cells
    n_intervals = 1440 // opts.interval_minutes

    origin = cell_index(grid, order_log.origin)
    dest = cell_index(grid, order_log.dest)
    kept = origin >= 0
    if not kept.any():
        raise CalibrationError(
            f"no order origin lies inside the area ({n} cells at resolution {resolution}); "
            "check --center/--radius, --cells or --resolution"
        )
    order_days = np.unique(order_log.day)
    interval = order_log.second // (opts.interval_minutes * 60)
    demand = estimate_demand(
        interval[kept], origin[kept], order_log.otype[kept], n, n_intervals, len(order_days)
    )
    both = kept & (dest >= 0)
    od, od_counts = estimate_od(origin[both], dest[both], grid.distance, opts.od_smoothing)

    names, platform_order = platform_names(driver_log.platforms)
    driver_cell = cell_index(grid, driver_log.cell)
    inside = driver_cell >= 0
    if not inside.any():
        raise CalibrationError(
            f"no driver snapshot lies inside the area ({n} cells at resolution {resolution})"
        )
    supply, supply_detail = estimate_supply(
        driver_log, inside, platform_order, opts.interval_minutes, opts.snapshot_minutes
    )

    trip_distance = grid.distance[origin[both], dest[both]]
    estimate, trips_used = estimate_trip_per_distance(
        order_log.duration[both], trip_distance, opts.interval_minutes
    )
    if opts.trip_per_distance is not None:
        trip_per_distance, trip_source = opts.trip_per_distance, "given (--trip-per-distance)"
    elif estimate is not None:
        trip_per_distance = estimate
        trip_source = f"estimated from {trips_used} trips with dropoff_at"
    else:
        trip_per_distance = DEFAULT_TRIP_PER_DISTANCE
        trip_source = (
            f"default (only {trips_used} usable trips with dropoff_at, {MIN_TRIPS} needed)"
            if order_log.has_dropoff
            else "default (the orders file has no dropoff_at column)"
        )

    description = (
        (f"{opts.description}; " if opts.description else "")
        + f"calibrated by marketsim calibrate from {Path(orders).name} ({int(kept.sum())} orders, "
        f"{len(order_days)} days) and {Path(drivers).name} ({int(inside.sum())} driver "
        f"snapshots, {supply_detail['days']} days); {n} H3 cells of resolution {resolution} "
        f"({area.method} area)"
    )
    try:
        profile = Profile(
            name=opts.name,
            cells=grid.cells,
            demand=demand,
            od=od,
            supply=supply,
            platforms=tuple(names),
            interval_minutes=opts.interval_minutes,
            trip_per_distance=float(trip_per_distance),
            center=grid.center,
            description=description,
        )
    except (ProfileError, ValueError) as err:
        raise CalibrationError(f"the estimated profile is not valid: {err}") from None

    summary = _summary(
        profile=profile,
        options=opts,
        area=area,
        order_log=order_log,
        driver_log=driver_log,
        kept=kept,
        both=both,
        inside=inside,
        order_days=order_days,
        od_counts=od_counts,
        supply_detail=supply_detail,
        trip=(trip_per_distance, trip_source, trips_used),
        files=(str(orders), str(drivers)),
        platform_order=platform_order,
    )
    return Calibration(profile, summary)


def _skipped(issues: Any) -> str:
    parts = [f"{n} {reason}" for reason, n in issues.counts.items()]
    return "skipped: " + (", ".join(parts) if parts else "none")


def _clock_label(t: int, interval_minutes: int) -> str:
    minutes = t * interval_minutes
    return f"{minutes // 60:02d}:{minutes % 60:02d}"


def _summary(
    *,
    profile: Profile,
    options: CalibrationOptions,
    area: Area,
    order_log: OrderLog,
    driver_log: DriverLog,
    kept: np.ndarray,
    both: np.ndarray,
    inside: np.ndarray,
    order_days: np.ndarray,
    od_counts: np.ndarray,
    supply_detail: dict[str, Any],
    trip: tuple[float, str, int],
    files: tuple[str, str],
    platform_order: np.ndarray,
) -> dict[str, Any]:
    L = profile.interval_minutes
    warnings: list[str] = []
    per_day = np.bincount(np.searchsorted(order_days, order_log.day))
    median_day = float(np.median(per_day))
    thin = [
        {"day": date.fromordinal(int(d)).isoformat(), "orders": int(k)}
        for d, k in zip(order_days, per_day, strict=True)
        if k < THIN_DAY_SHARE * median_day
    ]
    if thin:
        warnings.append(
            f"{len(thin)} day(s) hold fewer than {THIN_DAY_SHARE:.0%} of the median day's orders "
            "(partial days at the start or end of the export lower the means): "
            + ", ".join(d["day"] for d in thin[:5])
            + (" ..." if len(thin) > 5 else "")
        )
    driver_days = np.unique(driver_log.day)
    common = np.intersect1d(order_days, driver_days).size
    if common < max(len(order_days), len(driver_days)):
        warnings.append(
            f"the orders cover {len(order_days)} day(s), the drivers {len(driver_days)}, "
            f"{common} in common: demand and supply are averaged over different days"
        )
    if supply_detail["intervals_without_snapshots"]:
        warnings.append(
            f"{supply_detail['intervals_without_snapshots']} interval(s) of the day hold no "
            "driver snapshot on any day; their fleet is interpolated"
        )
    observed = supply_detail["observed_snapshot_seconds"]
    if (
        observed
        and abs(observed - options.snapshot_minutes * 60) > 0.25 * options.snapshot_minutes * 60
    ):
        warnings.append(
            f"driver snapshots come every {observed:.0f} s, but --snapshot-minutes is "
            f"{options.snapshot_minutes}: set it to the log's period"
        )
    supply = profile.supply
    p_off = offline_probability(supply)
    platforms: dict[str, Any] = {}
    raw_of = {int(platform_order[k]): raw for k, raw in enumerate(driver_log.platforms)}
    kept_platform = platform_order[driver_log.platform[inside]]
    for m, name in enumerate(profile.platforms):
        mask = kept_platform == m
        peak = int(np.argmax(supply[m]))
        growth = float(np.maximum(0.0, np.diff(supply[m])).sum())
        platforms[name] = {
            "name_in_file": raw_of[m],
            "snapshots_kept": int(mask.sum()),
            "distinct_drivers": int(np.unique(driver_log.driver[inside][mask]).size),
            "mean_online": round(float(supply[m].mean()), 4),
            "peak_online": round(float(supply[m, peak]), 4),
            "peak_interval": _clock_label(peak, L),
            "expected_new_drivers_per_day": round(float(supply[m, 0]) + growth, 4),
            "mean_offline_probability": round(float(p_off[m, :-1].mean()), 6)
            if supply.shape[1] > 1
            else 0.0,
        }
        if supply[m].max() == 0:
            warnings.append(f"{name} has no driver inside the area")
    type_counts = np.bincount(order_log.otype[kept], minlength=N_TYPES + 1)[1:]
    shares = type_counts / max(type_counts.sum(), 1)
    row_orders = od_counts.sum(axis=1)
    thin_rows = int((row_orders < options.od_smoothing).sum())
    if thin_rows:
        warnings.append(
            f"{thin_rows} origin cell(s) have fewer than {options.od_smoothing:g} orders with a "
            "destination in the area: their OD rows lean mostly on the distance-decay prior"
        )
    tpd, source, used = trip
    if source.startswith("default"):
        warnings.append(f"trip_per_distance kept at the {source}: {tpd}")
    area_share = float(kept.mean())
    if area.method != "auto" and area_share < 0.5:
        warnings.append(f"the area holds only {area_share:.0%} of the valid orders' origins")
    demand = profile.demand
    hourly = None
    if 60 % L == 0:
        hourly = [round(float(x), 4) for x in demand.sum(axis=(1, 2)).reshape(24, -1).sum(axis=1)]
    return {
        "files": {"orders": files[0], "drivers": files[1]},
        "profile": {
            "name": profile.name,
            "cells": profile.n_cells,
            "resolution": area.resolution,
            "center": profile.center,
            "grid_shape": list(profile.grid.shape),
            "interval_minutes": L,
            "intervals": profile.n_intervals,
            "platforms": list(profile.platforms),
            "trip_per_distance": round(float(tpd), 6),
            "trip_per_distance_source": source,
        },
        "area": {
            "method": area.method,
            **area.detail,
            "valid_origins_inside": round(area_share, 6),
        },
        "time": {
            "timezone": options.timezone or "each timestamp's own offset (UTC if none)",
            "order_days": len(order_days),
            "driver_days": len(driver_days),
            "first_day": date.fromordinal(int(min(order_days[0], driver_days[0]))).isoformat(),
            "last_day": date.fromordinal(int(max(order_days[-1], driver_days[-1]))).isoformat(),
            "median_orders_per_day": median_day,
            "thin_days": thin,
        },
        "orders": {
            "rows": order_log.rows,
            "skipped": order_log.issues.skipped,
            **order_log.issues.to_dict(),
            "valid": len(order_log),
            "origin_outside_area": int((~kept).sum()),
            "kept": int(kept.sum()),
            "dest_outside_area": int((kept & ~both).sum()),
            "daily_mean_in_area": round(float(demand.sum()), 4),
            "type_shares": {str(j + 1): round(float(s), 6) for j, s in enumerate(shares)},
            "discount_share": round(float(shares[0] + shares[2]), 6),
            "by_hour": hourly,
        },
        "drivers": {
            "rows": driver_log.rows,
            "skipped": driver_log.issues.skipped,
            **driver_log.issues.to_dict(),
            "valid": len(driver_log),
            "outside_area": int((~inside).sum()),
            "kept": int(inside.sum()),
            "snapshot_minutes": options.snapshot_minutes,
            "observed_snapshot_seconds": observed,
            "intervals_without_snapshots": supply_detail["intervals_without_snapshots"],
            "platforms": platforms,
        },
        "od": {
            "shape": list(profile.od.shape),
            "smoothing": options.od_smoothing,
            "prior": "pooled distance decay h(d)",
            "orders_used": int(od_counts.sum()),
            "origins_below_smoothing": thin_rows,
        },
        "trips": {"trip_per_distance": round(float(tpd), 6), "source": source, "trips_used": used},
        "warnings": warnings,
    }


def summary_text(summary: dict[str, Any]) -> str:
    """A readable rendering of the summary (printed, and written as ``*.summary.txt``)."""
    p, a, t, o, d = (summary[k] for k in ("profile", "area", "time", "orders", "drivers"))
    lines = [
        f"profile {p['name']}: {p['cells']} cells of resolution {p['resolution']} "
        f"({a['method']} area, centre {p['center']}, matrix {p['grid_shape'][0]}x"
        f"{p['grid_shape'][1]}), {p['intervals']} intervals of {p['interval_minutes']} min, "
        f"{len(p['platforms'])} platforms",
        f"days: {t['order_days']} with orders, {t['driver_days']} with drivers, "
        f"{t['first_day']} .. {t['last_day']} (time zone: {t['timezone']})",
    ]
    if a["method"] == "auto":
        lines.append(
            f"area: grown from {a['densest_cell']} to cover {a['coverage_target']:.0%} of order "
            f"origins ({a['origins_covered']:.1%} covered, {a['holes_filled']} hole cell(s) "
            f"filled, {a['bridge_cells']} bridge cell(s))"
        )
    else:
        lines.append(f"area: holds {a['valid_origins_inside']:.1%} of the valid orders' origins")
    lines.append(
        f"orders: {o['rows']} rows, {o['skipped']} skipped, {o['origin_outside_area']} with "
        f"origin outside the area, {o['kept']} kept ({o['dest_outside_area']} with destination "
        f"outside: demand only); {o['daily_mean_in_area']:.1f} per day"
    )
    lines.extend(_issue_lines("orders", o))
    shares = o["type_shares"]
    lines.append(
        f"order types: 1 {shares['1']:.1%}, 2 {shares['2']:.1%}, 3 {shares['3']:.1%} "
        f"(Discount Express requested: {o['discount_share']:.1%})"
    )
    lines.append(
        f"drivers: {d['rows']} rows, {d['skipped']} skipped, {d['outside_area']} outside the "
        f"area, {d['kept']} kept"
    )
    lines.extend(_issue_lines("drivers", d))
    for name, s in d["platforms"].items():
        alias = f" ({s['name_in_file']!r} in the file)" if s["name_in_file"] != name else ""
        lines.append(
            f"  {name}{alias}: mean fleet {s['mean_online']:.1f}, peak "
            f"{s['peak_online']:.1f} at {s['peak_interval']}, {s['distinct_drivers']} distinct "
            f"drivers, {s['expected_new_drivers_per_day']:.1f} new drivers a day, mean offline "
            f"probability {s['mean_offline_probability']:.3f}"
        )
    lines.append(
        f"od: {summary['od']['orders_used']} orders, smoothing {summary['od']['smoothing']:g} "
        f"pseudo-orders per origin toward the distance-decay prior"
    )
    lines.append(
        f"trip_per_distance: {p['trip_per_distance']:.3f} ({p['trip_per_distance_source']})"
    )
    for w in summary["warnings"]:
        lines.append(f"warning: {w}")
    return "\n".join(lines) + "\n"


def _issue_lines(what: str, section: dict[str, Any]) -> list[str]:
    if not section["by_reason"]:
        return []
    parts = [f"{n} {reason} ({REASONS[reason]})" for reason, n in section["by_reason"].items()]
    lines = [f"  {what} skipped: " + "; ".join(parts)]
    lines += [f"    line {e['line']}: {e['detail']}" for e in section["examples"]]
    return lines


def summary_paths(out: str | Path) -> tuple[Path, Path]:
    """``PROFILE.summary.json`` and ``PROFILE.summary.txt`` beside ``PROFILE.npz``."""
    out = Path(out)
    stem = out.name[: -len(".npz")] if out.name.endswith(".npz") else out.name
    return out.with_name(f"{stem}.summary.json"), out.with_name(f"{stem}.summary.txt")


def check_out(out: str | Path, force: bool = False) -> None:
    """Refuse an output that would overwrite files, before any work is done."""
    out = Path(out)
    if not out.name.endswith(".npz"):
        raise CalibrationError(f"--out must name a .npz file, got {out}")
    if not out.parent.is_dir():
        raise CalibrationError(f"--out: folder {out.parent} does not exist")
    if not force:
        existing = [p for p in (out, *summary_paths(out)) if p.exists()]
        if existing:
            raise CalibrationError(f"{existing[0]} exists; give --force to overwrite it")


def write_outputs(result: Calibration, out: str | Path, force: bool = False) -> tuple[Path, ...]:
    """Write the profile and its summaries; returns (profile, summary.json, summary.txt)."""
    check_out(out, force)
    out = Path(out)
    json_path, txt_path = summary_paths(out)
    save(result.profile, out)
    json_path.write_text(json.dumps(result.summary, indent=2) + "\n", encoding="utf-8")
    txt_path.write_text(summary_text(result.summary), encoding="utf-8")
    return out, json_path, txt_path


# --------------------------------------------------------------------------- command line


def _int_in(low: int, high: int | None = None) -> Callable[[str], int]:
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


def _interval(text: str) -> int:
    value = _int_in(1, 1440)(text)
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
        type=_int_in(0, 15),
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
        "--radius", type=_int_in(0), metavar="K", help="disk radius in grid steps (with --center)"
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
        type=_int_in(1, 1440),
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


class _OneLineParser(argparse.ArgumentParser):
    """argparse with the CLI's one-line errors (``marketsim: error: ...``, exit 2)."""

    def error(self, message: str) -> NoReturn:
        fail(message)


def fail(message: str) -> NoReturn:
    """Print ``marketsim: error: <message>`` on one line and exit 2 (the CLI's format)."""
    print(f"marketsim: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(2)


def run_verb(verb: str, add: Callable[[Any], Any], argv: Sequence[str] | None = None) -> int:
    """Run one verb with its own parser (``python -m marketsim.calibrate ...`` before the
    verb is wired into ``marketsim.cli``)."""
    parser = _OneLineParser(prog="marketsim")
    verbs = parser.add_subparsers(dest="command", parser_class=_OneLineParser)
    add(verbs)
    args = parser.parse_args([verb, *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.handler(args)
    except CalibrationError as err:
        fail(str(err))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m marketsim.calibrate --orders ... --drivers ... --out ...``."""
    return run_verb("calibrate", add_cli, argv)


if __name__ == "__main__":
    sys.exit(main())
