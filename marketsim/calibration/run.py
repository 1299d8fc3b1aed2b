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

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h3
import numpy as np

from marketsim.calibration.area import cell_index, read_cells_file, select_area
from marketsim.calibration.estimators import (
    estimate_demand,
    estimate_od,
    estimate_supply,
    estimate_trip_per_distance,
)
from marketsim.calibration.logs import (
    CalibrationError,
    parse_zone,
    read_drivers,
    read_orders,
)
from marketsim.calibration.options import (
    DEFAULT_RESOLUTION,
    DEFAULT_TRIP_PER_DISTANCE,
    MIN_TRIPS,
    Calibration,
    CalibrationOptions,
)
from marketsim.calibration.summary import _skipped, _summary
from marketsim.core.grid import HexGrid
from marketsim.core.profiles import Profile, ProfileError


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
