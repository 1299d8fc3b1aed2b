"""Steps per second of ``MarketEnv`` with fixed actions, for the default and scaled markets.

    .venv/bin/python benchmarks/bench_env.py                 # default + scaled markets
    .venv/bin/python benchmarks/bench_env.py --quick         # fewer repetitions
    .venv/bin/python benchmarks/bench_env.py --only default --only sparse   # some markets

The default ``beijing`` market and the first, sparse one (``beijing_sparse``, a tenth of the
volume) are measured in the same run, so their ratio is free of the host's drift.

One "step" is one ``ParallelEnv.step`` with all platforms acting (one 15-minute interval),
including observations and infos. Every market is measured ``--repeats`` times in one process,
interleaved, and the median is reported: the machines here are shared and noisy. Memory is the
peak resident set size of a separate child process per market (so markets do not mask each
other), measured with ``resource.getrusage``.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

MARKETS = {
    # name: (built-in profile, or radius of a synthetic one at the default's densities times
    # supply_scale and demand_scale; days per repetition)
    "default (beijing, 37 cells)": ("beijing", 1.0, 1.0, 10),
    "beijing_sparse (37 cells)": ("beijing_sparse", 1.0, 1.0, 10),
    "radius 6 (127 cells)": (6, 1.0, 1.0, 2),
    "radius 12 (469 cells)": (12, 1.0, 1.0, 1),
    "radius 20 (1,261 cells), x3": (20, 3.0, 3.0, 1),  # about 100,000 drivers at the peak
}


def make_env(market: str | int, supply: float, demand: float):
    from marketsim import MarketEnv, synthetic_profile

    if isinstance(market, str):
        return MarketEnv(profile=market)
    return MarketEnv(profile=synthetic_profile(market, supply, demand, seed=0))


def measure(market: str | int, supply: float, demand: float, days: int, repeats: int) -> dict:
    env = make_env(market, supply, demand)
    n = env.grid.n_cells
    actions = {a: np.full(n, 0.3, dtype=np.float32) for a in env.possible_agents}
    env.reset(seed=999_999)  # one untimed step: the matcher's compiled kernel loads on first use
    env.step(actions)
    rates, drivers = [], []
    for rep in range(repeats):
        steps, elapsed = 0, 0.0
        for day in range(days):
            env.reset(seed=1000 * rep + day)  # reset (drawing the day) is not timed
            start = time.perf_counter()
            while env.agents:
                _, _, _, _, infos = env.step(actions)
                steps += 1
            elapsed += time.perf_counter() - start
            drivers.append(max(len(env.market.fleet), 0))
        rates.append(steps / elapsed)
    peak_online = float(env.profile.supply.sum(axis=0).max())
    return {
        "cells": n,
        "peak_online_drivers": peak_online,
        "peak_orders_per_interval": float(env.profile.demand.sum(axis=(1, 2)).max()),
        "steps_per_s": rates,
        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="2 repetitions")
    parser.add_argument(
        "--only",
        action="append",
        metavar="WORD",
        help="measure only the markets whose name contains WORD (repeatable)",
    )
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    repeats = 2 if args.quick else args.repeats
    if args.child:
        market, supply, demand, days = MARKETS[args.child]
        print(json.dumps(measure(market, supply, demand, days, repeats)))
        return
    print(f"MarketEnv steps per second, fixed actions (0.3 everywhere); median of {repeats}")
    print(
        f"{'market':<32}{'cells':>7}{'drivers':>9}{'orders':>8}{'steps/s':>10}"
        f"{'min-max':>16}{'peak RSS':>10}"
    )
    names = [n for n in MARKETS if not args.only or any(w in n for w in args.only)]
    if not names:
        parser.error(f"--only matches no market; markets: {', '.join(MARKETS)}")
    for name in names:
        out = subprocess.run(
            [sys.executable, __file__, "--child", name, "--repeats", str(repeats)],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout)
        rates = r["steps_per_s"]
        print(
            f"{name:<32}{r['cells']:>7}{r['peak_online_drivers']:>9.0f}"
            f"{r['peak_orders_per_interval']:>8.0f}{statistics.median(rates):>10.0f}"
            f"{min(rates):>8.0f}-{max(rates):<7.0f}{r['max_rss_mb']:>8.0f} MB"
        )


if __name__ == "__main__":
    main()
