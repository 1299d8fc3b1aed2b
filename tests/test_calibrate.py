"""``marketsim calibrate`` on small hand-written logs (docs/calibration.md).

Binning (interval edges, time zones, day boundaries, days without data), the supply estimator
(distinct drivers per snapshot, slots, interpolation), the area (disk, auto with coverage,
holes and bridges, a cells file), every messy-data case with its count and line number,
``--strict``, the summary files, the command line (one-line errors), ``profiles.load``'s
rejections, and the shipped example city through ``MarketEnv``, PettingZoo and the runner.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import h3
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils import parallel_to_aec

from marketsim import MarketEnv, profiles
from marketsim.calibration import (
    CalibrationError,
    CalibrationOptions,
    calibrate,
    estimate_od,
    platform_names,
    summary_paths,
    summary_text,
    write_outputs,
)
from marketsim.calibration.cli import add_cli, options_from_args
from marketsim.calibration.cli import main as calibrate_main
from marketsim.calibration.logs import read_drivers, read_orders
from marketsim.core.profiles import ProfileError, synthetic_profile

ROOT = Path(__file__).parents[1]
RES = 7
C = h3.latlng_to_cell(22.5431, 114.0579, RES)  # central Shenzhen
CENTER = h3.cell_to_latlng(C)
RING1 = sorted(set(h3.grid_disk(C, 1)) - {C})
FAR = sorted(set(h3.grid_ring(C, 3)))[0]
ORDER_HEADER = "order_id,created_at,origin_lat,origin_lng,dest_lat,dest_lng,order_type"
DRIVER_HEADER = "driver_id,platform,timestamp,lat,lng"


def at(cell: str) -> str:
    lat, lng = h3.cell_to_latlng(cell)
    return f"{lat:.6f},{lng:.6f}"


def order(oid: object, ts: str, origin: str = C, dest: str = C, kind: object = 1) -> str:
    return f"{oid},{ts},{at(origin)},{at(dest)},{kind}"


def driver(did: object, platform: str, ts: str, cell: str = C) -> str:
    return f"{did},{platform},{ts},{at(cell)}"


def write(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text(header + "\n" + "".join(r + "\n" for r in rows), encoding="utf-8")
    return path


ONE_DRIVER = [driver("a", "platform_1", "2024-04-01T08:00:00")]


def run(
    tmp_path: Path,
    orders: list[str],
    drivers: list[str] = ONE_DRIVER,
    order_header: str = ORDER_HEADER,
    **options: object,
):
    o = write(tmp_path / "orders.csv", order_header, orders)
    d = write(tmp_path / "drivers.csv", DRIVER_HEADER, drivers)
    defaults: dict[str, object] = {"resolution": RES, "center": CENTER, "radius": 0}
    defaults.update(options)
    return calibrate(o, d, CalibrationOptions(**defaults))


# --- time binning --------------------------------------------------------------------------


def test_interval_edges_and_day_boundaries(tmp_path: Path) -> None:
    result = run(
        tmp_path,
        [
            order(1, "2024-04-01T00:00:00"),  # t = 0 of day 1
            order(2, "2024-04-01T08:14:59"),  # last second of t = 32
            order(3, "2024-04-01T08:15:00"),  # first second of t = 33
            order(4, "2024-04-01T23:59:59"),  # t = 95 of day 1
            order(5, "2024-04-02T00:00:00"),  # t = 0 of day 2
        ],
    )
    d = result.profile.demand[:, 0, 0]  # one cell, type 1
    assert result.summary["time"]["order_days"] == 2
    expected = np.zeros(96)
    expected[[0, 32, 33, 95]] = [2 / 2, 1 / 2, 1 / 2, 1 / 2]
    np.testing.assert_allclose(d, expected)
    assert result.profile.demand[:, :, 1:].sum() == 0


def test_interval_length_is_configurable(tmp_path: Path) -> None:
    result = run(
        tmp_path,
        [order(1, "2024-04-01T08:29:59"), order(2, "2024-04-01T08:30:00")],
        interval_minutes=30,
        snapshot_minutes=5,
    )
    assert result.profile.n_intervals == 48 and result.profile.interval_minutes == 30
    assert result.profile.demand[16, 0, 0] == 1 and result.profile.demand[17, 0, 0] == 1


def test_timezone_converts_offsets_and_keeps_naive_times(tmp_path: Path) -> None:
    rows = [
        order(1, "2024-04-01T16:30:00+00:00"),  # 00:30 on 2 April in Shanghai
        order(2, "2024-04-01T16:30:00"),  # naive: already local time
        order(3, "2024-04-01T16:30:00Z"),  # as the first
    ]
    local = run(tmp_path, rows, timezone="Asia/Shanghai")
    d = local.profile.demand[:, 0, 0]
    assert local.summary["time"]["order_days"] == 2
    assert d[2] == pytest.approx(2 / 2) and d[66] == pytest.approx(1 / 2) and d.sum() == 1.5

    own = run(tmp_path, rows)  # no --timezone: as written (the offset's own wall clock)
    assert own.summary["time"]["order_days"] == 1
    assert own.profile.demand[66, 0, 0] == 3


def test_each_timestamp_keeps_its_own_offset_without_timezone(tmp_path: Path) -> None:
    rows = [order(1, "2024-04-01T08:00:00+08:00"), order(2, "2024-04-01T08:00:00-05:00")]
    result = run(tmp_path, rows)
    assert result.profile.demand[32, 0, 0] == 2
    shanghai = run(tmp_path, rows, timezone="Asia/Shanghai")  # 08:00 and 21:00 local
    assert shanghai.profile.demand[32, 0, 0] == 1 and shanghai.profile.demand[84, 0, 0] == 1


def test_days_without_data_are_not_zero_demand_days(tmp_path: Path) -> None:
    rows = [order(k, "2024-04-01T09:00:00") for k in range(2)]
    rows += [order(10 + k, "2024-04-03T09:00:00") for k in range(4)]  # 2 April: no data at all
    result = run(tmp_path, rows)
    assert result.summary["time"]["order_days"] == 2
    assert result.profile.demand[36, 0, 0] == pytest.approx(3.0)  # (2 + 4) / 2, not / 3


def test_partial_days_and_days_without_drivers_are_flagged(tmp_path: Path) -> None:
    rows = [order(f"a{k}", "2024-04-01T09:00:00") for k in range(10)]
    rows += [order(f"b{k}", "2024-04-02T09:00:00") for k in range(10)]
    rows += [order("c", "2024-04-03T23:50:00")]  # the export stops early on 3 April
    result = run(tmp_path, rows)
    time = result.summary["time"]
    assert time["thin_days"] == [{"day": "2024-04-03", "orders": 1}]
    assert time["order_days"] == 3 and time["driver_days"] == 1
    warnings = " ".join(result.summary["warnings"])
    assert "1 day(s) hold fewer than 50% of the median day's orders" in warnings
    assert "the orders cover 3 day(s), the drivers 1, 1 in common" in warnings


def test_types_are_binned_separately(tmp_path: Path) -> None:
    rows = [order(k, "2024-04-01T10:00:00", kind=1 + k % 3) for k in range(9)]
    rows.append(order(99, "2024-04-01T10:00:00", kind=2))
    result = run(tmp_path, rows)
    np.testing.assert_array_equal(result.profile.demand[40, 0], [3, 4, 3])
    assert result.summary["orders"]["type_shares"] == {"1": 0.3, "2": 0.4, "3": 0.3}


# --- supply -------------------------------------------------------------------------------


def test_supply_counts_distinct_drivers_per_snapshot_then_averages(tmp_path: Path) -> None:
    drivers = [
        # day 1, interval 32 (08:00-08:15): platform A has 2, 2, 3 drivers at its snapshots
        driver("a1", "A", "2024-04-01T08:00:00"),
        driver("a2", "A", "2024-04-01T08:00:00"),
        driver("a2", "A", "2024-04-01T08:00:00"),  # the same driver twice: counted once
        driver("a1", "A", "2024-04-01T08:05:00"),
        driver("a2", "A", "2024-04-01T08:05:00"),
        driver("a1", "A", "2024-04-01T08:10:00"),
        driver("a2", "A", "2024-04-01T08:10:00"),
        driver("a3", "A", "2024-04-01T08:10:00"),
        driver("b1", "B", "2024-04-01T08:05:00"),  # B: 0, 1, 0
        # day 2, interval 32: one snapshot only, one A driver (B: none)
        driver("a1", "A", "2024-04-02T08:00:00"),
    ]
    result = run(tmp_path, [order(1, "2024-04-01T08:00:00")], drivers)
    supply = result.profile.supply
    assert result.profile.platforms == ("A", "B")
    assert supply[0, 32] == pytest.approx((7 / 3 + 1) / 2)
    assert supply[1, 32] == pytest.approx((1 / 3 + 0) / 2)
    # Only interval 32 has snapshots: the others are interpolated (here: constant).
    np.testing.assert_allclose(supply[:, 0], supply[:, 32])
    assert result.summary["drivers"]["intervals_without_snapshots"] == 95
    assert result.summary["drivers"]["platforms"]["A"]["distinct_drivers"] == 3


def test_supply_interpolates_intervals_without_snapshots(tmp_path: Path) -> None:
    drivers = [driver("a1", "P", "2024-04-01T08:00:00")]
    drivers += [driver(f"a{k}", "P", "2024-04-01T08:30:00") for k in range(3)]  # t = 34
    result = run(tmp_path, [order(1, "2024-04-01T08:00:00")], drivers)
    s = result.profile.supply[0]
    assert s[32] == 1 and s[34] == 3 and s[33] == pytest.approx(2.0)


def test_snapshot_times_are_binned_into_slots(tmp_path: Path) -> None:
    # Jittered timestamps of one five-minute snapshot are one slot: a1 is counted once.
    drivers = [
        driver("a1", "P", "2024-04-01T08:00:03"),
        driver("a1", "P", "2024-04-01T08:00:07"),
        driver("a2", "P", "2024-04-01T08:04:59"),
    ]
    result = run(tmp_path, [order(1, "2024-04-01T08:00:00")], drivers)
    assert result.profile.supply[0, 32] == 2


def test_platform_names_are_kept_numbers_prefixed_and_sorted_naturally() -> None:
    names, index = platform_names(["platform_10", "1", "didi", "platform_2"])
    assert names == ["didi", "platform_1", "platform_2", "platform_10"]
    assert [names[k] for k in index] == ["platform_10", "platform_1", "didi", "platform_2"]
    with pytest.raises(CalibrationError, match="same profile name"):
        platform_names(["1", "platform_1"])


def test_drivers_outside_the_area_are_dropped_and_counted(tmp_path: Path) -> None:
    drivers = ONE_DRIVER + [driver("x", "platform_1", "2024-04-01T08:00:00", FAR)]
    result = run(tmp_path, [order(1, "2024-04-01T08:00:00")], drivers)
    assert result.summary["drivers"]["outside_area"] == 1
    assert result.summary["drivers"]["kept"] == 1
    assert result.profile.supply[0, 32] == 1


# --- area ---------------------------------------------------------------------------------


def test_disk_area_keeps_the_disk_and_counts_points_outside(tmp_path: Path) -> None:
    rows = [order(k, "2024-04-01T09:00:00", RING1[k % 6], C) for k in range(12)]
    rows.append(order(100, "2024-04-01T09:00:00", FAR, C))  # origin outside: dropped
    rows.append(order(101, "2024-04-01T09:00:00", C, FAR))  # destination outside: demand only
    result = run(tmp_path, rows, radius=1)
    assert set(result.profile.cells) == set(h3.grid_disk(C, 1))
    assert result.profile.center == C
    o = result.summary["orders"]
    assert (o["valid"], o["origin_outside_area"], o["kept"], o["dest_outside_area"]) == (
        14,
        1,
        13,
        1,
    )
    assert result.profile.demand.sum() == 13
    assert result.summary["od"]["orders_used"] == 12


def test_auto_area_grows_from_the_densest_cell_to_the_coverage(tmp_path: Path) -> None:
    rows = [order(f"c{k}", "2024-04-01T09:00:00", C) for k in range(50)]
    rows += [order(f"r{k}", "2024-04-01T09:00:00", RING1[k % 6]) for k in range(60)]
    rows += [order(f"f{k}", "2024-04-01T09:00:00", FAR) for k in range(3)]
    result = run(tmp_path, rows, center=None, radius=None, coverage=0.95)
    assert set(result.profile.cells) == set(h3.grid_disk(C, 1))  # 110 / 113 >= 95%, FAR out
    area = result.summary["area"]
    assert area["method"] == "auto" and area["densest_cell"] == C
    assert area["origins_covered"] == pytest.approx(110 / 113, abs=1e-6)
    assert result.summary["orders"]["origin_outside_area"] == 3
    # A lower coverage keeps fewer cells: 50 + 10 k >= 0.5 * 113 needs one ring cell.
    small = run(tmp_path, rows, center=None, radius=None, coverage=0.5)
    assert len(small.profile.cells) == 2 and C in small.profile.cells


def test_auto_area_fills_holes(tmp_path: Path) -> None:
    rows = [order(k, "2024-04-01T09:00:00", RING1[k % 6]) for k in range(60)]  # C is empty
    result = run(tmp_path, rows, center=None, radius=None, coverage=1.0)
    assert set(result.profile.cells) == set(h3.grid_disk(C, 1))
    assert result.summary["area"]["holes_filled"] == 1


def test_auto_area_bridges_islands_to_stay_connected(tmp_path: Path) -> None:
    rows = [order(f"c{k}", "2024-04-01T09:00:00", C) for k in range(10)]
    rows += [order(f"f{k}", "2024-04-01T09:00:00", FAR) for k in range(5)]
    result = run(tmp_path, rows, center=None, radius=None, coverage=1.0)
    cells = set(result.profile.cells)
    assert {C, FAR} <= cells and len(cells) == 4  # the grid path C .. FAR
    grid = result.profile.grid
    reached, frontier = {0}, [0]
    while frontier:
        for nb in grid.neighbors[frontier.pop()]:
            if nb >= 0 and nb not in reached:
                reached.add(int(nb))
                frontier.append(int(nb))
    assert len(reached) == grid.n_cells, "the auto area is not connected"


def test_cells_file_area_and_its_resolution(tmp_path: Path) -> None:
    cells = tmp_path / "cells.txt"
    cells.write_text("# my district\n" + "\n".join(h3.grid_disk(C, 1)) + "\n\n" + C + "\n")
    rows = [order(k, "2024-04-01T09:00:00", RING1[k % 6]) for k in range(6)]
    result = run(tmp_path, rows, center=None, radius=None, resolution=None, cells_file=cells)
    assert set(result.profile.cells) == set(h3.grid_disk(C, 1))
    assert result.summary["area"]["method"] == "file"
    with pytest.raises(CalibrationError, match="differs from the resolution 7"):
        run(tmp_path, rows, center=None, radius=None, resolution=6, cells_file=cells)
    cells.write_text("not-a-cell\n")
    with pytest.raises(CalibrationError, match="line 1: 'not-a-cell' is not an H3 cell"):
        run(tmp_path, rows, center=None, radius=None, resolution=None, cells_file=cells)


def test_an_area_without_orders_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="no order origin lies inside the area"):
        run(tmp_path, [order(1, "2024-04-01T09:00:00", FAR)])
    with pytest.raises(CalibrationError, match="no driver snapshot lies inside the area"):
        run(
            tmp_path,
            [order(1, "2024-04-01T09:00:00")],
            [driver("a", "P", "2024-04-01T08:00:00", FAR)],
        )


def test_od_is_smoothed_toward_a_distance_decay_prior() -> None:
    distance = np.array([[0, 1, 2], [1, 0, 1], [2, 1, 0]])
    origin = np.array([0] * 8 + [1] * 2)
    dest = np.array([1] * 6 + [0] * 2 + [1, 2])
    od, counts = estimate_od(origin, dest, distance, smoothing=2.0)
    np.testing.assert_allclose(od.sum(axis=1), 1.0)
    assert counts[0, 1] == 6 and counts[2].sum() == 0
    # h(d) = trips of distance d / (sum over origins of trips x cells at distance d):
    # h(0) = 3 / (8 + 2), h(1) = 7 / (8 * 1 + 2 * 2), h(2) = 0 / 8 (no such trip seen).
    h = np.array([3 / 10, 7 / 12, 0.0])
    prior0 = h[distance[0]] / h[distance[0]].sum()
    np.testing.assert_allclose(od[0], (counts[0] + 2 * prior0) / (8 + 2))
    prior2 = h[distance[2]] / h[distance[2]].sum()
    np.testing.assert_allclose(od[2], prior2)  # no order from cell 2: the prior itself
    raw, _ = estimate_od(origin, dest, distance, smoothing=0.0)
    np.testing.assert_allclose(raw[0], counts[0] / 8)


# --- messy data ---------------------------------------------------------------------------


MESSY_ORDERS = [
    order(1, "2024-04-01T09:00:00"),  # line 2: good
    "2,2024-04-01T09:00:00,22.5",  # line 3: malformed_row
    order(3, "2024-04-01T09:00:00", kind=""),  # line 4: missing_field (order_type)
    order(4, "yesterday at nine"),  # line 5: bad_timestamp
    "5,2024-04-01T09:00:00,abc,114.05,22.54,114.05,1",  # line 6: bad_coordinates
    "6,2024-04-01T09:00:00,95.0,114.05,22.54,114.05,1",  # line 7: bad_coordinates (range)
    "7,2024-04-01T09:00:00,nan,114.05,22.54,114.05,1",  # line 8: bad_coordinates (NaN)
    order(8, "2024-04-01T09:00:00", kind=4),  # line 9: bad_order_type (premium)
    order(1, "2024-04-01T09:05:00"),  # line 10: duplicate_order
    "",  # line 11: blank, ignored
    order(9, "2024-04-01T09:10:00", kind=3),  # line 12: good
    ",2024-04-01T09:00:00," + at(C) + "," + at(C) + ",1",  # line 13: missing_field (order_id)
]


def test_messy_orders_are_skipped_counted_and_reported(tmp_path: Path) -> None:
    result = run(tmp_path, MESSY_ORDERS)
    o = result.summary["orders"]
    assert o["rows"] == 11 and o["valid"] == 2 and o["skipped"] == 9
    assert o["by_reason"] == {
        "malformed_row": 1,
        "missing_field": 2,
        "bad_timestamp": 1,
        "bad_coordinates": 3,
        "bad_order_type": 1,
        "duplicate_order": 1,
    }
    examples = [(e["line"], e["reason"]) for e in o["examples"]]
    assert examples == [
        (3, "malformed_row"),
        (4, "missing_field"),
        (5, "bad_timestamp"),
        (6, "bad_coordinates"),
        (7, "bad_coordinates"),
    ]
    assert "order_type" in o["examples"][1]["detail"]
    assert result.profile.demand.sum() == 2 and result.profile.demand[36, 0, 2] == 1
    text = summary_text(result.summary)
    assert "9 skipped" in text and "line 5: created_at 'yesterday at nine'" in text


def test_messy_drivers_are_skipped_counted_and_reported(tmp_path: Path) -> None:
    drivers = [
        driver("a", "P", "2024-04-01T08:00:00"),  # line 2: good
        "b,P,2024-04-01T08:00:00",  # line 3: malformed_row
        driver("c", "", "2024-04-01T08:00:00"),  # line 4: missing_field (platform)
        driver("d", "P", "2024-04-01 8h"),  # line 5: bad_timestamp
        "e,P,2024-04-01T08:00:00,22.5,200.0",  # line 6: bad_coordinates
        driver("f", "P", "2024-04-01 8h"),  # line 7: bad_timestamp (cached text, still counted)
    ]
    result = run(tmp_path, [order(1, "2024-04-01T08:00:00")], drivers)
    d = result.summary["drivers"]
    assert d["rows"] == 6 and d["valid"] == 1 and d["skipped"] == 5
    assert d["by_reason"] == {
        "malformed_row": 1,
        "missing_field": 1,
        "bad_timestamp": 2,
        "bad_coordinates": 1,
    }
    assert [e["line"] for e in d["examples"]] == [3, 4, 5, 6, 7]


def test_bad_dropoff_keeps_the_order_without_its_duration(tmp_path: Path) -> None:
    header = ORDER_HEADER + ",dropoff_at"
    rows = [
        order(1, "2024-04-01T09:00:00") + ",2024-04-01T08:00:00",  # before created_at
        order(2, "2024-04-01T09:00:00") + ",soon",
        order(3, "2024-04-01T09:00:00") + ",",  # empty: unknown, not an issue
        order(4, "2024-04-01T09:00:00"),  # cut off before dropoff_at: fine
    ]
    result = run(tmp_path, rows, order_header=header)
    o = result.summary["orders"]
    assert o["kept"] == 4 and o["skipped"] == 0
    assert o["by_reason"] == {"bad_dropoff": 2}
    assert "default" in result.summary["trips"]["source"]
    with pytest.raises(CalibrationError, match="line 2: dropoff_at"):
        run(tmp_path, rows, order_header=header, strict=True)


def test_strict_makes_the_first_bad_row_an_error(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match=r"orders.csv line 3: 3 fields, expected 7"):
        run(tmp_path, MESSY_ORDERS, strict=True)
    # Points outside the area are not bad data: --strict accepts them.
    rows = [order(1, "2024-04-01T09:00:00"), order(2, "2024-04-01T09:00:00", FAR)]
    assert run(tmp_path, rows, strict=True).summary["orders"]["origin_outside_area"] == 1


def test_file_level_problems_are_errors_whatever_strict_says(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="missing column.*order_type"):
        run(
            tmp_path, [], order_header="order_id,created_at,origin_lat,origin_lng,dest_lat,dest_lng"
        )
    with pytest.raises(CalibrationError, match="empty file"):
        (tmp_path / "empty.csv").write_text("")
        read_orders(tmp_path / "empty.csv", RES)
    with pytest.raises(CalibrationError, match="no such file"):
        read_drivers(tmp_path / "nowhere.csv", RES)
    with pytest.raises(CalibrationError, match="no usable order row.*1 bad_timestamp"):
        run(tmp_path, [order(1, "never")])


def test_columns_are_found_by_name_in_any_order(tmp_path: Path) -> None:
    lat, lng = at(C).split(",")
    path = tmp_path / "orders.csv"
    path.write_text(
        "order_type,dest_lng,dest_lat,extra,origin_lng,origin_lat,created_at,order_id\n"
        f"2,{lng},{lat},x,{lng},{lat},2024-04-01T09:00:00,o1\n"
    )
    log = read_orders(path, RES)
    assert len(log) == 1 and log.otype[0] == 2 and h3.int_to_str(int(log.origin[0])) == C


def test_gzip_files_are_read(tmp_path: Path) -> None:
    import gzip

    plain = write(tmp_path / "orders.csv", ORDER_HEADER, [order(1, "2024-04-01T09:00:00")])
    packed = tmp_path / "orders.csv.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    assert len(read_orders(packed, RES)) == 1


# --- outputs and the command line ---------------------------------------------------------


def test_outputs_are_written_beside_the_profile_and_not_overwritten(tmp_path: Path) -> None:
    result = run(tmp_path, [order(1, "2024-04-01T09:00:00")])
    out = tmp_path / "city.npz"
    paths = write_outputs(result, out)
    assert paths == (out, tmp_path / "city.summary.json", tmp_path / "city.summary.txt")
    assert summary_paths(out) == paths[1:]
    summary = json.loads(paths[1].read_text())
    for key in ("order_days", "driver_days"):
        assert summary["time"][key] == 1
    assert summary["drivers"]["platforms"]["platform_1"]["mean_online"] == 1.0
    assert "order types: 1 100.0%" in paths[2].read_text()
    loaded = profiles.load(out)
    np.testing.assert_array_equal(loaded.demand, result.profile.demand)
    assert loaded.cells == result.profile.cells
    with pytest.raises(CalibrationError, match="exists; give --force"):
        write_outputs(result, out)
    write_outputs(result, out, force=True)


def cli(*args: object, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marketsim.calibration.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_calibrates_and_reports_errors_on_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    write(tmp_path / "orders.csv", ORDER_HEADER, MESSY_ORDERS)
    write(tmp_path / "drivers.csv", DRIVER_HEADER, ONE_DRIVER)
    base = ["--orders", "orders.csv", "--drivers", "drivers.csv", "--resolution", RES]
    disk = ["--center", f"{CENTER[0]},{CENTER[1]}", "--radius", 1]
    ok = cli(*base, "--out", "city.npz", *disk, cwd=tmp_path)  # the real entry point
    assert ok.returncode == 0, ok.stderr
    assert "9 skipped" in ok.stdout and "profile: city.npz" in ok.stdout
    assert profiles.load(tmp_path / "city.npz").name == "city"
    failed = cli(*base, "--out", "city.npz", cwd=tmp_path)
    assert failed.returncode == 2 and "Traceback" not in failed.stderr
    assert failed.stderr == "marketsim: error: city.npz exists; give --force to overwrite it\n"

    monkeypatch.chdir(tmp_path)  # the other cases in-process: same parser, same messages
    bad = {
        ("--out", "x.npz", "--interval", "7"): "--interval: must divide a day",
        ("--out", "x.npz", "--center", "1,2"): "needs --radius",
        ("--out", "x.npz", "--radius", "2"): "needs --center",
        ("--out", "x.npz", "--center", "1,2", "--radius", "1", "--cells", "auto"): "not allowed",
        ("--out", "x.npz", "--center", "north"): "must be LAT,LNG",
        ("--out", "x.npz", "--timezone", "Mars/Olympus"): "unknown time zone",
        ("--out", "x.npz", "--resolution", "16"): "--resolution: must lie in [0, 15], got 16",
        (
            "--out",
            "x.npz",
            "--snapshot-minutes",
            "4",
        ): "--snapshot-minutes: must divide the interval (15), got 4",
        ("--out", "x.npz", "--coverage", "0"): "--coverage: must lie in (0, 1], got 0.0",
        ("--out", "x.csv"): "must name a .npz file",
        ("--out", "x.npz", "--strict"): "orders.csv line 3",
        ("--out", "x.npz", "--cells", "missing.txt"): "cannot read the cells file",
        ("--drivers", "x.csv", "--out", "x.npz"): "x.csv: no such file",
    }
    for extra, words in bad.items():
        with pytest.raises(SystemExit) as stop:
            calibrate_main([*map(str, base), *extra])
        assert stop.value.code == 2, extra
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("marketsim: error: "), lines
        assert words in lines[0], (extra, lines[0])
    assert not (tmp_path / "x.npz").exists()  # failed runs write nothing


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"interval_minutes": 7}, "--interval: must divide a day (1440 minutes), got 7"),
        ({"resolution": 16}, "--resolution: must lie in [0, 15], got 16"),
        ({"resolution": True}, "--resolution: must be an integer, got a boolean (true)"),
        ({"center": (1.0, 2.0)}, "--center: needs --radius K"),
        ({"radius": 1}, "--radius: needs --center LAT,LNG"),
        ({"center": (91.0, 2.0), "radius": 1}, "--center: must be LAT,LNG in degrees"),
        ({"snapshot_minutes": 4}, "--snapshot-minutes: must divide the interval (15), got 4"),
        ({"coverage": 1.5}, "--coverage: must lie in (0, 1], got 1.5"),
        ({"od_smoothing": -1}, "--od-smoothing: must be >= 0, got -1.0"),
        ({"trip_per_distance": math.inf}, "--trip-per-distance: must be finite"),
        ({"timezone": "Mars/Olympus"}, "--timezone: unknown time zone 'Mars/Olympus'"),
        ({"resolutoin": 6}, "unknown key 'resolutoin'; did you mean 'resolution'?"),
    ],
)
def test_the_options_model_holds_the_rules_and_names_the_flag(options, words: str) -> None:
    """The Python API and the CLI share one check per option (the model's)."""
    with pytest.raises(CalibrationError) as caught:
        CalibrationOptions(**options)
    assert words in str(caught.value) and "\n" not in str(caught.value)


def test_the_cli_flags_are_the_options_models_fields() -> None:
    parser = argparse.ArgumentParser(prog="marketsim")
    add_cli(parser.add_subparsers(dest="command"))
    plain = parser.parse_args(["calibrate", "--orders", "o", "--drivers", "d", "--out", "p.npz"])
    assert options_from_args(plain) == CalibrationOptions(name="p")  # the model's defaults
    given = parser.parse_args(
        ["calibrate", "--orders", "o", "--drivers", "d", "--out", "p.npz", "--interval", "30"]
        + ["--snapshot-minutes", "10", "--center", "39.9,116.4", "--radius", "2", "--strict"]
        + ["--od-smoothing", "0", "--timezone", "UTC", "--description", "from 2024"]
    )
    assert options_from_args(given) == CalibrationOptions(
        name="p",
        interval_minutes=30,
        snapshot_minutes=10,
        center=(39.9, 116.4),
        radius=2,
        strict=True,
        od_smoothing=0.0,
        timezone="UTC",
        description="from 2024",
    )


def test_add_cli_registers_a_verb_with_a_handler(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="marketsim")
    add_cli(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["calibrate", "--orders", "o", "--drivers", "d", "--out", "p.npz"])
    assert args.command == "calibrate" and callable(args.handler)
    assert args.cells is None and args.interval == 15 and args.resolution is None  # None: auto
    with pytest.raises(CalibrationError, match="no such file"):
        args.handler(args)


# --- profile files ------------------------------------------------------------------------


def _profile_file(path: Path, **changes: object) -> Path:
    """A saved synthetic profile with some arrays or meta fields replaced."""
    profiles.save(synthetic_profile(radius=1, resolution=RES, center=CENTER), path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["meta"]))
    for key, value in changes.items():
        if key in arrays and key != "meta":
            arrays[key] = value
        else:
            meta[key] = value
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        (
            {"version": 99},
            "version 99 is not supported (this marketsim reads version 1; the file was written by "
            "a newer marketsim)",
        ),
        ({"format": "other"}, "not a marketsim profile (format 'other'"),
        ({"supply": np.ones((4, 96))}, "supply must have shape (n_platforms=5, T=96)"),
        ({"demand": np.ones((96, 8, 3))}, "demand must have shape (T, n_cells=7"),
        ({"od": np.full((7, 7), 0.5)}, "od rows must sum to 1 (7 do not; origin 0 sums to 3.5)"),
        ({"od": np.ones((3, 7, 7)) / 7}, "od must have shape (n_cells, n_cells) = (7, 7)"),
        ({"resolution": 6}, "meta.resolution is 6 but the cells are of resolution 7"),
        ({"platforms": ["a", "a", "b", "c", "d"]}, "platform names repeat"),
        ({"fares": {"base": 0.6, "tip": 1}}, "meta.fares has unknown field(s) tip"),
        ({"demand": -np.ones((96, 7, 3))}, "demand must be non-negative"),
    ],
)
def test_load_rejects_bad_profiles_with_a_clear_message(
    tmp_path: Path, changes: dict, words: str
) -> None:
    path = _profile_file(tmp_path / "bad.npz", **changes)
    with pytest.raises(ProfileError) as err:
        profiles.load(path)
    assert words in str(err.value) and str(path) in str(err.value)


def test_load_rejects_broken_files(tmp_path: Path) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, meta=np.array("{not json"), cells=np.array(["x"]))
    with pytest.raises(ProfileError, match="meta is not JSON"):
        profiles.load(path)
    path.write_text("not a zip")
    with pytest.raises(ProfileError, match="not a readable profile file"):
        profiles.load(path)
    meta = {"format": "marketsim-profile", "version": 1}
    np.savez(path, meta=np.array(json.dumps(meta)), cells=np.array([C]))
    with pytest.raises(ProfileError, match="missing demand, od, supply, meta.name"):
        profiles.load(path)


# --- the shipped example city -------------------------------------------------------------

CITY = ROOT / "scenarios" / "profiles" / "shenzhen.npz"


def test_shipped_city_profile_is_another_city_and_resolution() -> None:
    city = profiles.load(CITY)
    assert city.grid.resolution == 7 and city.n_cells not in (37,) and city.n_platforms == 3
    assert city.platforms == ("platform_1", "platform_2", "platform_3")
    assert "SYNTHETIC" in city.description
    lat, lng = h3.cell_to_latlng(city.center)
    assert 22 < lat < 23 and 113.5 < lng < 114.5  # Shenzhen
    assert city.supply[0].mean() > city.supply[1].mean() > city.supply[2].mean()
    np.testing.assert_allclose(city.od.sum(axis=1), 1.0)


def test_shipped_city_passes_pettingzoo_conformance() -> None:
    env = MarketEnv(profile=str(CITY))
    assert env.possible_agents == ["platform_1", "platform_2", "platform_3"]
    assert env.action_space("platform_1").shape == (env.grid.n_cells,)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=100)
    assert [str(w.message) for w in caught if "pettingzoo" in w.filename] == []
    api_test(parallel_to_aec(MarketEnv(profile=str(CITY))), num_cycles=100)


def test_city_scenario_runs_through_the_runner(tmp_path: Path) -> None:
    from marketsim.lab.runs import run_scenario
    from marketsim.lab.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "shenzhen.yaml")
    assert list(scenario.platforms) == ["platform_1", "platform_2", "platform_3"]
    out = run_scenario(scenario, episodes=1, out_dir=tmp_path / "run", progress=False)
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 3  # header + one row per platform
    assert (out / "report.md").is_file()
