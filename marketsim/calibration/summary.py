"""What a calibration tells its user: the summary's JSON and text, and the output files."""

from __future__ import annotations

import json
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np

from marketsim.calibration.area import Area
from marketsim.calibration.logs import (
    REASONS,
    CalibrationError,
    DriverLog,
    OrderLog,
)
from marketsim.calibration.options import THIN_DAY_SHARE, Calibration, CalibrationOptions
from marketsim.core.fleet import offline_probability
from marketsim.core.profiles import N_TYPES, Profile, save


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
