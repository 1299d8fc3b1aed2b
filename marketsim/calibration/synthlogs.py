"""Synthetic order and driver logs drawn from a known profile (``marketsim synth-logs``).

They have the formats ``marketsim calibrate`` reads (``marketsim.calibration.logs``), so the
round trip profile -> logs -> profile can be checked against the truth
(``tests/test_synthlogs.py``).

Orders, day by day: arrivals of each interval, cell and type are Poisson(d[t, i, j]) and
destinations follow the OD rows, drawn exactly as the simulator draws them
(``marketsim.core.demand.draw_day``). Each order gets a creation time uniform within its interval,
and origin and destination points uniform inside their cells (rejection sampling in the cell's
boundary polygon, shrunk by 3% toward the centre so that rounding to six decimals never moves a
point across an edge). With ``dropoff=True`` an order also gets ``dropoff_at``: its duration is
``trip_per_distance * max(d, 0.5)`` intervals times a log-normal factor of mean 1 (sigma 0.3),
d the grid distance of the trip.

Drivers: the paper's online/offline process (section 6.2) without the simulator's busy-driver
rule, per platform and day. The day starts with Poisson(n[m, 0]) drivers; between t and t + 1
each online driver leaves with probability p(t) = max(0, (n[m,t] - n[m,t+1]) / n[m,t]) and
Poisson(max(0, n[m,t+1] - n[m,t])) new drivers join. The online count of interval t is then
Poisson(n[m, t]) exactly, so the calibrated fleet can be checked against n[m, t] with a known
standard error. Every online driver writes one snapshot every ``snapshot_minutes`` (at
hh:00, hh:05, ...), at a point uniform over the area (drivers roam; new simulated drivers are
placed uniformly too). Driver ids run on per platform across days.

Times are written as local wall-clock time of ``timezone`` with its UTC offset
(``2024-04-01T08:05:00+08:00``); interval 0 is local midnight.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from datetime import date, datetime, timedelta
from pathlib import Path
from typing import Any

import h3
import numpy as np

from marketsim.calibration.cli import zone_name
from marketsim.calibration.logs import DRIVER_COLUMNS, ORDER_COLUMNS, CalibrationError, parse_zone
from marketsim.core.demand import draw_day
from marketsim.core.fleet import offline_probability
from marketsim.core.profiles import Profile, ProfileError
from marketsim.core.profiles import get as get_profile
from marketsim.lab.cliargs import integer, run_verb

__all__ = ["CellSampler", "SynthLogs", "add_cli", "synth_logs"]

DEFAULT_START = date(2024, 4, 1)  # the first day of the paper's data window
DURATION_SIGMA = 0.3  # log-normal spread of trip durations
SHRINK = 0.97  # sampling polygon / cell polygon, about the cell centre
_CHUNK = 200_000


@dataclass(frozen=True)
class SynthLogs:
    """What ``synth_logs`` wrote. Attributes: orders and drivers (the CSV paths), meta (the
    JSON record beside them), n_orders, n_snapshots, days."""

    orders: Path
    drivers: Path
    meta: Path
    n_orders: int
    n_snapshots: int
    days: int


class CellSampler:
    """Uniform random points inside H3 cells, vectorised.

    Each cell's boundary is projected on a local plane (x = longitude * cos(latitude of the
    centre), y = latitude), shrunk by ``SHRINK`` toward the centre, and points drawn uniformly
    in its bounding box are kept when they fall inside the (convex) polygon.
    """

    def __init__(self, cells: tuple[str, ...]) -> None:
        polygons = [np.array(h3.cell_to_boundary(c), dtype=np.float64) for c in cells]
        n_vertices = max(len(p) for p in polygons)
        self.center = np.array([h3.cell_to_latlng(c) for c in cells], dtype=np.float64)
        self.scale = np.cos(np.radians(self.center[:, 0]))  # degrees of lng -> plane units
        vertices = np.empty((len(cells), n_vertices, 2))
        for k, poly in enumerate(polygons):
            rel = poly - self.center[k]
            rel[:, 1] *= self.scale[k]
            rel *= SHRINK
            if _signed_area(rel) < 0:  # make every polygon counter-clockwise
                rel = rel[::-1]
            # Pad by repeating the first vertex: a zero-length edge accepts every point.
            vertices[k, : len(rel)] = rel
            vertices[k, len(rel) :] = rel[0]
        self.vertices = vertices  # (n_cells, V, 2) as (dlat, dlng * scale)
        self.low = vertices.min(axis=1)
        self.high = vertices.max(axis=1)

    def sample(self, cell: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(len(cell), 2) latitude and longitude, one point inside each given cell index."""
        out = np.empty((len(cell), 2))
        for start in range(0, len(cell), _CHUNK):
            index = cell[start : start + _CHUNK]
            out[start : start + len(index)] = self._sample(index, rng)
        return out

    def _sample(self, cell: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        rel = np.empty((len(cell), 2))
        todo = np.arange(len(cell))
        while todo.size:
            c = cell[todo]
            low, high = self.low[c], self.high[c]
            point = low + rng.random((todo.size, 2)) * (high - low)
            edge_start = self.vertices[c]
            edge = np.roll(edge_start, -1, axis=1) - edge_start
            offset = point[:, None, :] - edge_start
            cross = edge[..., 0] * offset[..., 1] - edge[..., 1] * offset[..., 0]
            inside = (cross >= 0).all(axis=1)
            rel[todo[inside]] = point[inside]
            todo = todo[~inside]
        lat = self.center[cell, 0] + rel[:, 0]
        lng = self.center[cell, 1] + rel[:, 1] / self.scale[cell]
        return np.stack([lat, lng], axis=1)


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


class _Stamps:
    """ISO 8601 text of (day offset, second of the day) in a time zone, fast."""

    def __init__(self, start: date, days: int, zone_name: str) -> None:
        zone = parse_zone(zone_name)
        self.dates = [(start + timedelta(days=k)).isoformat() for k in range(days + 1)]
        self.clock = [f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}" for s in range(86400)]
        self.offsets = []  # per (day, hour): the zone's UTC offset at that wall-clock hour
        for k in range(days + 1):
            day = start + timedelta(days=k)
            for hour in range(24):
                off = datetime(day.year, day.month, day.day, hour, tzinfo=zone).utcoffset()
                minutes = int(off.total_seconds() // 60) if off is not None else 0
                sign = "+" if minutes >= 0 else "-"
                self.offsets.append(f"{sign}{abs(minutes) // 60:02d}:{abs(minutes) % 60:02d}")

    def __call__(self, day: np.ndarray, second: np.ndarray) -> list[str]:
        day = day + second // 86400
        second = second % 86400
        dates, clock, offsets = self.dates, self.clock, self.offsets
        last = len(dates) - 1
        return [
            f"{dates[min(d, last)]}T{clock[s]}{offsets[min(d, last) * 24 + s // 3600]}"
            for d, s in zip(day.tolist(), second.tolist(), strict=True)
        ]


def synth_logs(
    profile: Profile | str | Path,
    days: int,
    out_dir: str | Path,
    *,
    seed: int = 0,
    start: date = DEFAULT_START,
    timezone: str = "UTC",
    snapshot_minutes: int = 5,
    dropoff: bool = True,
    force: bool = False,
) -> SynthLogs:
    """Write ``orders.csv``, ``drivers.csv`` and ``synth-logs.json`` into ``out_dir``.

    Args:
        profile: a ``Profile``, a built-in name (``beijing``) or a profile path.
        days: consecutive days to simulate, from ``start``.
        seed: root seed; day k uses ``SeedSequence(seed).spawn(days)[k]``.
        timezone: IANA zone whose wall-clock time the intervals are.
        snapshot_minutes: driver snapshot period; divides the profile's interval.
        dropoff: write a ``dropoff_at`` column.
        force: overwrite existing logs in ``out_dir``.

    Raises:
        CalibrationError: bad arguments, an unknown profile, or logs already in ``out_dir``.
    """
    try:
        prof = get_profile(profile)
    except ProfileError as err:
        raise CalibrationError(str(err)) from None
    if days < 1:
        raise CalibrationError(f"--days must be >= 1, got {days}")
    interval = prof.interval_minutes
    if snapshot_minutes < 1 or interval % snapshot_minutes:
        raise CalibrationError(
            f"--snapshot-minutes must divide the profile's interval ({interval}), "
            f"got {snapshot_minutes}"
        )
    out = Path(out_dir)
    paths = (out / "orders.csv", out / "drivers.csv", out / "synth-logs.json")
    if out.exists() and not out.is_dir():
        raise CalibrationError(f"--out {out} is a file, not a folder")
    if not force:
        existing = [p for p in paths if p.exists()]
        if existing:
            raise CalibrationError(f"{existing[0]} exists; give --force to overwrite it")
    stamps = _Stamps(start, days, timezone)
    out.mkdir(parents=True, exist_ok=True)

    sampler = CellSampler(prof.grid.cells)
    P = prof.n_platforms
    per_interval = interval // snapshot_minutes
    p_off = offline_probability(prof.supply)
    growth = np.maximum(0.0, np.diff(prof.supply, axis=1))
    next_id = np.zeros(P, dtype=np.int64)
    n_orders = n_snapshots = 0
    tmp = [p.with_name(p.name + ".tmp") for p in paths[:2]]
    with open(tmp[0], "w", newline="") as orders_fh, open(tmp[1], "w", newline="") as drivers_fh:
        orders_fh.write(",".join(ORDER_COLUMNS) + (",dropoff_at" if dropoff else "") + "\n")
        drivers_fh.write(",".join(DRIVER_COLUMNS) + "\n")
        for k, day_seq in enumerate(np.random.SeedSequence(seed).spawn(days)):
            demand_rng, supply_rng, place_rng = (np.random.default_rng(s) for s in day_seq.spawn(3))
            n_orders += _write_orders(
                orders_fh, prof, k, n_orders, demand_rng, place_rng, sampler, stamps, dropoff
            )
            rows = _driver_rows(prof, p_off, growth, next_id, supply_rng, per_interval)
            n_snapshots += _write_drivers(
                drivers_fh, prof, k, rows, snapshot_minutes, place_rng, sampler, stamps
            )
    for t, p in zip(tmp, paths[:2], strict=True):
        t.replace(p)
    meta = {
        "profile": prof.name,
        "source": str(profile) if not isinstance(profile, Profile) else prof.name,
        "days": days,
        "start": start.isoformat(),
        "timezone": timezone,
        "seed": seed,
        "snapshot_minutes": snapshot_minutes,
        "dropoff": dropoff,
        "orders": n_orders,
        "snapshots": n_snapshots,
        "cells": list(prof.cells),
        "center": prof.center,
        "resolution": prof.grid.resolution,
    }
    paths[2].write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return SynthLogs(paths[0], paths[1], paths[2], n_orders, n_snapshots, days)


def _write_orders(
    fh: Any,
    prof: Profile,
    day: int,
    first_id: int,
    demand_rng: np.random.Generator,
    place_rng: np.random.Generator,
    sampler: CellSampler,
    stamps: _Stamps,
    dropoff: bool,
) -> int:
    orders = draw_day(prof, prof.n_intervals, demand_rng)
    n = len(orders.origin)
    if n == 0:
        return 0
    seconds = prof.interval_minutes * 60
    t = np.repeat(np.arange(prof.n_intervals), np.diff(orders.start))
    second = t * seconds + np.floor(place_rng.random(n) * seconds).astype(np.int64)
    # Shuffle within the day, so the file is not sorted by cell (real exports are by time).
    order = np.argsort(second, kind="stable")
    second = second[order]
    origin, dest, otype = orders.origin[order], orders.dest[order], orders.otype[order]
    o = sampler.sample(origin, place_rng)
    d = sampler.sample(dest, place_rng)
    days = np.full(n, day, dtype=np.int64)
    created = stamps(days, second)
    columns = [
        [f"o{first_id + j}" for j in range(n)],
        created,
        [f"{x:.6f}" for x in o[:, 0].tolist()],
        [f"{x:.6f}" for x in o[:, 1].tolist()],
        [f"{x:.6f}" for x in d[:, 0].tolist()],
        [f"{x:.6f}" for x in d[:, 1].tolist()],
        [str(x) for x in otype.tolist()],
    ]
    if dropoff:
        distance = prof.grid.distance[origin, dest]
        noise = place_rng.lognormal(-0.5 * DURATION_SIGMA**2, DURATION_SIGMA, n)
        trip = prof.trip_per_distance * np.maximum(distance, 0.5) * noise * seconds
        columns.append(stamps(days, second + np.rint(trip).astype(np.int64)))
    fh.writelines(",".join(row) + "\n" for row in zip(*columns, strict=True))
    return n


def _driver_rows(
    prof: Profile,
    p_off: np.ndarray,
    growth: np.ndarray,
    next_id: np.ndarray,
    rng: np.random.Generator,
    per_interval: int,
) -> list[tuple[int, int, np.ndarray]]:
    """(interval, platform, online driver ids) of one day: the paper's birth-death process."""
    rows = []
    T = prof.n_intervals
    for m in range(prof.n_platforms):
        n0 = int(rng.poisson(prof.supply[m, 0]))
        online = next_id[m] + np.arange(n0)
        next_id[m] += n0
        for t in range(T):
            rows.append((t, m, online))
            if t + 1 < T:
                stay = rng.random(online.size) >= p_off[m, t]
                joins = int(rng.poisson(growth[m, t]))
                online = np.concatenate([online[stay], next_id[m] + np.arange(joins)])
                next_id[m] += joins
    return rows


def _write_drivers(
    fh: Any,
    prof: Profile,
    day: int,
    rows: list[tuple[int, int, np.ndarray]],
    snapshot_minutes: int,
    rng: np.random.Generator,
    sampler: CellSampler,
    stamps: _Stamps,
) -> int:
    per_interval = prof.interval_minutes // snapshot_minutes
    ids, platform, second = [], [], []
    for t, m, online in rows:
        for s in range(per_interval):
            ids.append(online)
            platform.append(np.full(online.size, m, dtype=np.int64))
            when = (t * prof.interval_minutes + s * snapshot_minutes) * 60
            second.append(np.full(online.size, when, dtype=np.int64))
    driver = np.concatenate(ids)
    plat = np.concatenate(platform)
    sec = np.concatenate(second)
    n = driver.size
    if n == 0:
        return 0
    order = np.lexsort((driver, plat, sec))  # by time, like an export
    driver, plat, sec = driver[order], plat[order], sec[order]
    cell = rng.integers(0, prof.n_cells, size=n)
    point = sampler.sample(cell, rng)
    names = [prof.platforms[m] for m in range(prof.n_platforms)]
    text = stamps(np.full(n, day, dtype=np.int64), sec)
    fh.writelines(
        f"d{m + 1}-{k},{names[m]},{ts},{lat:.6f},{lng:.6f}\n"
        for k, m, ts, lat, lng in zip(
            driver.tolist(),
            plat.tolist(),
            text,
            point[:, 0].tolist(),
            point[:, 1].tolist(),
            strict=True,
        )
    )
    return n


# --------------------------------------------------------------------------- command line


def _start_date(text: str) -> date:
    try:
        return date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a date YYYY-MM-DD, got {text!r}") from None


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``synth-logs`` verb to an argparse subparsers object.

    The verb's parser gets ``handler=run_cli`` as a default: the CLI calls
    ``args.handler(args)``, which returns the exit code and raises ``CalibrationError`` (one
    line) on bad input.
    """
    parser = subparsers.add_parser(
        "synth-logs",
        help="simulate order and driver logs from a known profile (to check calibrate)",
        description="Draw DAYS of orders.csv and drivers.csv from a profile, in the formats "
        "marketsim calibrate reads (docs/calibration.md), plus synth-logs.json recording how.",
    )
    parser.add_argument("profile", metavar="PROFILE", help="built-in name (beijing) or .npz path")
    parser.add_argument("--days", type=integer(1), required=True, metavar="N", help="days")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument("--seed", type=integer(0), default=0, metavar="S", help="seed (0)")
    parser.add_argument(
        "--start-date",
        type=_start_date,
        default=DEFAULT_START,
        metavar="YYYY-MM-DD",
        help=f"first day (default {DEFAULT_START.isoformat()})",
    )
    parser.add_argument(
        "--timezone", type=zone_name, default="UTC", metavar="TZ", help="zone (default UTC)"
    )
    parser.add_argument(
        "--snapshot-minutes", type=integer(1, 1440), default=5, metavar="M", help="(default 5)"
    )
    parser.add_argument("--no-dropoff", action="store_true", help="omit the dropoff_at column")
    parser.add_argument("--force", action="store_true", help="overwrite existing logs")
    parser.set_defaults(handler=run_cli)
    return parser


def run_cli(args: argparse.Namespace) -> int:
    """``marketsim synth-logs``: returns 0; raises ``CalibrationError`` on bad input."""
    result = synth_logs(
        args.profile,
        args.days,
        args.out,
        seed=args.seed,
        start=args.start_date,
        timezone=args.timezone,
        snapshot_minutes=args.snapshot_minutes,
        dropoff=not args.no_dropoff,
        force=args.force,
    )
    print(
        f"wrote {result.n_orders} orders to {result.orders} and {result.n_snapshots} driver "
        f"snapshots to {result.drivers} ({result.days} days)"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m marketsim.calibration.synthlogs PROFILE --days N --out DIR``."""
    return run_verb("synth-logs", add_cli, (CalibrationError,), argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
