"""The estimators of a profile from binned logs: demand, OD, supply, trip durations (the paper's
section 6.2; ``docs/calibration.md``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from marketsim.calibration.logs import (
    DriverLog,
)
from marketsim.calibration.options import MAX_TRIP_SECONDS, MIN_TRIPS
from marketsim.core.profiles import N_TYPES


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
