"""Time ``marketsim calibrate`` on 1 million orders and 3 million driver snapshots.

    .venv/bin/python benchmarks/bench_calibrate.py                  # 1M orders, 3M snapshots
    .venv/bin/python benchmarks/bench_calibrate.py --scale 0.1      # a tenth, for a quick look
    .venv/bin/python benchmarks/bench_calibrate.py --data /tmp/logs # reuse generated logs

The logs are drawn with ``synth-logs`` from a synthetic profile (radius 8, 217 H3 cells of
resolution 7, three platforms, with ``dropoff_at``) over 30 days, its demand and supply scaled
so the files hold about 1,000,000 orders and 3,000,000 snapshots. Generation is not timed.
Each calibration (``--cells auto``, the default path through every estimator) runs in a fresh
child process that reports its wall time and its peak resident set size
(``resource.getrusage``); the median of ``--repeats`` runs is printed, with the range.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ORDERS = 1_000_000
SNAPSHOTS = 3_000_000
DAYS = 30
RADIUS = 8
CENTER = (22.5431, 114.0579)  # Shenzhen
RESOLUTION = 7

CHILD = """
import json, resource, sys, time
from marketsim.calibration import CalibrationOptions, calibrate, write_outputs
start = time.perf_counter()
result = calibrate(sys.argv[1], sys.argv[2], CalibrationOptions(resolution={res}))
write_outputs(result, sys.argv[3], force=True)
seconds = time.perf_counter() - start
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
print(json.dumps({{"seconds": seconds, "peak_rss_mb": peak_mb,
                  "orders": result.summary["orders"]["rows"],
                  "snapshots": result.summary["drivers"]["rows"]}}))
"""


def generate(folder: Path, scale: float) -> tuple[Path, Path]:
    from marketsim.calibration.synthlogs import synth_logs
    from marketsim.core.profiles import SPARSE_PARAMS, synthetic_profile

    orders, drivers = folder / "orders.csv", folder / "drivers.csv"
    if orders.exists() and drivers.exists():
        return orders, drivers
    base = synthetic_profile(
        RADIUS,
        resolution=RESOLUTION,
        center=CENTER,
        params=dataclasses.replace(SPARSE_PARAMS, platform_shares=(0.5, 0.3, 0.2)),
    )
    per_day_orders = float(base.demand.sum())
    per_day_snapshots = float(base.supply.sum()) * base.interval_minutes / 5
    profile = synthetic_profile(
        RADIUS,
        supply_scale=scale * SNAPSHOTS / (DAYS * per_day_snapshots),
        demand_scale=scale * ORDERS / (DAYS * per_day_orders),
        resolution=RESOLUTION,
        center=CENTER,
        params=dataclasses.replace(SPARSE_PARAMS, platform_shares=(0.5, 0.3, 0.2)),
        name="bench",
    )
    print(f"generating about {scale * ORDERS:,.0f} orders and {scale * SNAPSHOTS:,.0f} snapshots")
    logs = synth_logs(profile, DAYS, folder, seed=0, timezone="Asia/Shanghai", force=True)
    print(f"wrote {logs.n_orders:,} orders and {logs.n_snapshots:,} snapshots to {folder}")
    return logs.orders, logs.drivers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scale", type=float, default=1.0, help="share of the full size")
    parser.add_argument("--repeats", type=int, default=3, help="calibrations to time")
    parser.add_argument("--data", type=Path, help="folder for the logs (kept; reused if present)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.data or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        orders, drivers = generate(folder, args.scale)
        runs = []
        for rep in range(args.repeats):
            out = Path(tmp) / f"bench_{rep}.npz"
            child = subprocess.run(
                [sys.executable, "-c", CHILD.format(res=RESOLUTION), orders, drivers, out],
                capture_output=True,
                text=True,
                check=True,
            )
            run = json.loads(child.stdout.strip().splitlines()[-1])
            runs.append(run)
            print(f"run {rep + 1}: {run['seconds']:.1f} s, peak RSS {run['peak_rss_mb']:.0f} MB")
    seconds = [r["seconds"] for r in runs]
    memory = [r["peak_rss_mb"] for r in runs]
    print(
        f"calibrate {runs[0]['orders']:,} orders + {runs[0]['snapshots']:,} snapshots: "
        f"median {statistics.median(seconds):.1f} s (range {min(seconds):.1f}-{max(seconds):.1f}), "
        f"peak RSS median {statistics.median(memory):.0f} MB over {len(runs)} runs"
    )


if __name__ == "__main__":
    main()
