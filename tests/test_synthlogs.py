"""``marketsim synth-logs`` and the round trip profile -> logs -> profile.

The round trip draws D = 20 days from a known synthetic profile (19 H3 cells of resolution 7
around Shenzhen, three platforms) and checks every estimate against the truth within k = 4
standard errors that follow from the sample size (docs/calibration.md, "How exact"):

- per-cell daily demand: a day's orders of cell i are Poisson(L_i), L_i = sum_t,j d[t, i, j];
  the mean over D days has standard error sqrt(L_i / D);
- the hourly shape: likewise per hour of the day, sqrt(H_h / D);
- the type shares of N orders: sqrt(s (1 - s) / N);
- the fleet n[m, t]: the synthetic driver process makes the online count of each interval
  Poisson(n[m, t]) on each day, so sqrt(n[m, t] / D);
- each OD row: multinomial noise of the row's n_i orders, 0.5 * sum_k 2 sqrt(p_k (1 - p_k) / n_i)
  in total variation, plus at most alpha / (n_i + alpha) for the smoothing;
- trip_per_distance: the least-squares slope's standard error under the log-normal factor.
"""

from __future__ import annotations

import csv
import dataclasses
from datetime import date
from pathlib import Path

import h3
import numpy as np
import pytest

from marketsim.calibration import CalibrationOptions, calibrate
from marketsim.calibration.logs import CalibrationError, read_drivers, read_orders
from marketsim.calibration.synthlogs import DURATION_SIGMA, CellSampler, synth_logs
from marketsim.calibration.synthlogs import main as synth_main
from marketsim.core.profiles import SPARSE_PARAMS, synthetic_profile

DAYS = 20
K = 4.0  # standard errors allowed
# A small city at the sparse profile's densities (a few hundred orders a day keep the logs
# small), with three platforms.
TRUTH = synthetic_profile(
    radius=2,
    seed=3,
    resolution=7,
    center=(22.5431, 114.0579),
    params=dataclasses.replace(SPARSE_PARAMS, platform_shares=(0.5, 0.3, 0.2)),
    name="truth",
)
ZONE = "Asia/Shanghai"


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("logs")
    logs = synth_logs(TRUTH, DAYS, folder, seed=1, timezone=ZONE)
    lat, lng = h3.cell_to_latlng(TRUTH.center)
    options = CalibrationOptions(resolution=7, center=(lat, lng), radius=2, timezone=ZONE)
    return logs, calibrate(logs.orders, logs.drivers, options)


def test_round_trip_recovers_the_area_days_and_names(round_trip) -> None:
    logs, result = round_trip
    est = result.profile
    assert est.cells == TRUTH.cells and est.center == TRUTH.center  # same action order
    assert est.platforms == TRUTH.platforms
    s = result.summary
    assert s["time"]["order_days"] == DAYS and s["time"]["driver_days"] == DAYS
    assert s["orders"]["skipped"] == 0 and s["orders"]["origin_outside_area"] == 0
    assert s["drivers"]["skipped"] == 0 and s["drivers"]["outside_area"] == 0
    assert s["orders"]["kept"] == logs.n_orders and s["drivers"]["kept"] == logs.n_snapshots
    assert s["drivers"]["observed_snapshot_seconds"] == 300
    assert s["warnings"] == []


def test_round_trip_demand_per_cell_hour_and_type(round_trip) -> None:
    _, result = round_trip
    est, true = result.profile.demand, TRUTH.demand
    daily, daily_hat = true.sum(axis=(0, 2)), est.sum(axis=(0, 2))
    z = (daily_hat - daily) / np.sqrt(daily / DAYS)
    assert np.abs(z).max() < K, f"per-cell daily demand off by {np.abs(z).max():.1f} SE"

    hourly = true.sum(axis=(1, 2)).reshape(24, -1).sum(axis=1)
    hourly_hat = est.sum(axis=(1, 2)).reshape(24, -1).sum(axis=1)
    z = (hourly_hat - hourly) / np.sqrt(hourly / DAYS)
    assert np.abs(z).max() < K, f"hourly shape off by {np.abs(z).max():.1f} SE"
    # The shape really is recovered: morning and evening peaks where the truth has them.
    assert abs(int(np.argmax(hourly_hat[:12])) - int(np.argmax(hourly[:12]))) <= 1
    assert abs(int(np.argmax(hourly_hat[12:])) - int(np.argmax(hourly[12:]))) <= 1

    n = est.sum() * DAYS
    shares, shares_hat = true.sum(axis=(0, 1)) / true.sum(), est.sum(axis=(0, 1)) / est.sum()
    z = (shares_hat - shares) / np.sqrt(shares * (1 - shares) / n)
    assert np.abs(z).max() < K, f"type shares off by {np.abs(z).max():.1f} SE"
    assert result.summary["orders"]["type_shares"]["1"] == pytest.approx(shares_hat[0], abs=1e-6)


def test_round_trip_fleet_per_platform_and_interval(round_trip) -> None:
    _, result = round_trip
    true, est = TRUTH.supply, result.profile.supply
    z = (est - true) / np.sqrt(true / DAYS)
    assert np.abs(z).max() < K, f"fleet off by {np.abs(z).max():.1f} SE"
    # The mean fleet of the day: its intervals are correlated (drivers stay online for hours),
    # but its standard deviation is at most the mean of theirs (triangle inequality).
    se = np.sqrt(true / DAYS).mean(axis=1)
    assert (np.abs(est.mean(axis=1) - true.mean(axis=1)) < K * se).all()
    assert (np.argsort(-est.mean(axis=1)) == [0, 1, 2]).all()  # the fleets' order is kept


def test_round_trip_od_rows(round_trip) -> None:
    _, result = round_trip
    true, est = TRUTH.od, result.profile.od
    n_i = result.profile.demand.sum(axis=(0, 2)) * DAYS  # every destination is inside
    alpha = result.summary["od"]["smoothing"]
    bound = (np.sqrt(true * (1 - true) / n_i[:, None]) * 2).sum(axis=1) / 2 + alpha / (n_i + alpha)
    tv = 0.5 * np.abs(est - true).sum(axis=1)
    assert (tv < bound).all(), f"OD rows: total variation {tv.max():.3f} vs bound {bound.min():.3f}"
    assert tv.max() < 0.1


def test_round_trip_trip_per_distance(round_trip) -> None:
    _, result = round_trip
    # Trips with d >= 1 under the truth's demand and OD, as the estimator sees them.
    weight = TRUTH.demand.sum(axis=(0, 2))[:, None] * TRUTH.od
    d = TRUTH.grid.distance.astype(float)
    w = np.where(d >= 1, weight, 0.0)
    m2, m4 = (w * d**2).sum() / w.sum(), (w * d**4).sum() / w.sum()
    used = result.summary["trips"]["trips_used"]
    spread = np.sqrt(np.exp(DURATION_SIGMA**2) - 1)  # sd of the log-normal factor of mean 1
    se = TRUTH.trip_per_distance * spread * np.sqrt(m4 / (used * m2**2))
    assert abs(result.profile.trip_per_distance - TRUTH.trip_per_distance) < K * se
    assert "estimated from" in result.summary["trips"]["source"]


def test_auto_area_with_full_coverage_finds_the_whole_disk(round_trip) -> None:
    logs, _ = round_trip
    result = calibrate(
        logs.orders,
        logs.drivers,
        CalibrationOptions(resolution=7, coverage=1.0, timezone=ZONE),
    )
    assert set(result.profile.cells) == set(TRUTH.cells)
    assert result.profile.center == TRUTH.center  # the disk's most central cell


def test_logs_have_the_documented_format(round_trip) -> None:
    logs, _ = round_trip
    with open(logs.orders, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == [
        "order_id",
        "created_at",
        "origin_lat",
        "origin_lng",
        "dest_lat",
        "dest_lng",
        "order_type",
        "dropoff_at",
    ]
    assert rows[1][1].startswith("2024-04-01T") and rows[1][1].endswith("+08:00")
    assert {r[6] for r in rows[1:]} == {"1", "2", "3"}
    with open(logs.drivers, newline="") as fh:
        drivers = list(csv.reader(fh))
    assert drivers[0] == ["driver_id", "platform", "timestamp", "lat", "lng"]
    minutes = {int(r[2][14:16]) for r in drivers[1:]}
    assert minutes == set(range(0, 60, 5))  # snapshots every five minutes, on the clock
    assert {r[1] for r in drivers[1:]} == set(TRUTH.platforms)


def test_points_fall_inside_their_cells() -> None:
    rng = np.random.default_rng(0)
    for cells in (TRUTH.cells, tuple(h3.grid_disk(h3.latlng_to_cell(64.1, -21.9, 5), 1))):
        sampler = CellSampler(cells)
        index = rng.integers(0, len(cells), 3000)
        points = sampler.sample(index, rng)
        res = h3.get_resolution(cells[0])
        # Rounded as the CSV writes them (six decimals), still inside.
        got = [h3.latlng_to_cell(round(a, 6), round(b, 6), res) for a, b in points]
        assert got == [cells[k] for k in index]
    pentagon = h3.get_pentagons(6)[0]
    points = CellSampler((pentagon,)).sample(np.zeros(500, dtype=np.int64), rng)
    assert {h3.latlng_to_cell(a, b, 6) for a, b in points} == {pentagon}


def test_points_are_spread_over_the_whole_cell() -> None:
    # Uniform inside the (shrunk) hexagon: the mean is near the centre, and points reach out
    # to nearly the boundary.
    cell = TRUTH.center
    sampler = CellSampler((cell,))
    points = sampler.sample(np.zeros(20000, dtype=np.int64), np.random.default_rng(1))
    lat, lng = h3.cell_to_latlng(cell)
    edge = h3.average_hexagon_edge_length(7, unit="km") / 111.0  # degrees, roughly
    assert abs(points[:, 0].mean() - lat) < 0.02 * edge
    assert np.abs(points[:, 0] - lat).max() > 0.8 * edge


def test_same_seed_same_logs_other_seed_other_logs(tmp_path: Path) -> None:
    a = synth_logs(TRUTH, 1, tmp_path / "a", seed=5)
    b = synth_logs(TRUTH, 1, tmp_path / "b", seed=5)
    c = synth_logs(TRUTH, 1, tmp_path / "c", seed=6)
    assert a.orders.read_bytes() == b.orders.read_bytes()
    assert a.drivers.read_bytes() == b.drivers.read_bytes()
    assert a.orders.read_bytes() != c.orders.read_bytes()


def test_options_start_date_timezone_and_no_dropoff(tmp_path: Path) -> None:
    logs = synth_logs(
        "beijing", 1, tmp_path, seed=0, start=date(2024, 7, 1), timezone="UTC", dropoff=False
    )
    orders = read_orders(logs.orders, 6)
    assert not orders.has_dropoff and np.isnan(orders.duration).all()
    assert set(orders.day.tolist()) == {date(2024, 7, 1).toordinal()}
    first = logs.orders.read_text().splitlines()[1]
    assert "2024-07-01T" in first and first.split(",")[1].endswith("+00:00")
    drivers = read_drivers(logs.drivers, 6)
    assert len(drivers) == logs.n_snapshots
    result = calibrate(logs.orders, logs.drivers, CalibrationOptions(timezone="UTC"))
    assert "no dropoff_at column" in result.summary["trips"]["source"]
    assert result.profile.trip_per_distance == 0.7


def test_synth_logs_refuses_to_overwrite_and_rejects_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    synth_logs(TRUTH, 1, tmp_path)
    with pytest.raises(CalibrationError, match="orders.csv exists; give --force"):
        synth_logs(TRUTH, 1, tmp_path)
    synth_logs(TRUTH, 1, tmp_path, force=True)
    with pytest.raises(CalibrationError, match="unknown built-in profile|no such profile"):
        synth_logs("atlantis", 1, tmp_path / "x")
    with pytest.raises(CalibrationError, match="--snapshot-minutes must divide"):
        synth_logs(TRUTH, 1, tmp_path / "x", snapshot_minutes=7)

    cases = {
        ("beijing", "--out", str(tmp_path / "y"), "--days", "0"): "--days: must be an integer",
        ("beijing", "--out", str(tmp_path / "y")): "the following arguments are required: --days",
        ("nowhere.npz", "--days", "1", "--out", str(tmp_path / "y")): "no such profile file",
        ("beijing", "--days", "1", "--out", str(tmp_path)): "exists; give --force",
        ("beijing", "--days", "1", "--out", "z", "--start-date", "April"): "must be a date",
        ("beijing", "--days", "1", "--out", "z", "--timezone", "Nowhere"): "unknown time zone",
    }
    for argv, words in cases.items():
        with pytest.raises(SystemExit) as stop:
            synth_main(list(argv))
        assert stop.value.code == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("marketsim: error: "), lines
        assert words in lines[0], (argv, lines[0])
    assert not (tmp_path / "y").exists() and not Path("z").exists()
