"""Wall time of a small tournament with 1 and 2 workers on the local and the Ray backend.

The tournament: 4 entrants (always_accept, threshold, fixed_ratio 0.3, and pi-DDPG trained
for ``--train-episodes`` days in each match) x 2 seats x 1 background x ``--seeds`` seeds,
3 greedy evaluation days per match, on the default market (the whole day unless
``--horizon``). Each configuration runs into a fresh folder; the time includes starting the
workers (the process pool's fork server, or ``ray.init`` and Ray's workers) and writing
``results.csv``, not the report. The script checks that every configuration wrote the same
``results.csv``, byte for byte, and prints a Markdown table for ``docs/performance.md``.

On a shared machine other jobs come and go, so the configurations are run in turn,
``--repeats`` times, and the table gives each one's median (the load average before each run
is printed beside it).

Usage: ``.venv/bin/python benchmarks/bench_tournament.py [--horizon 96] [--train-episodes 3]
[--seeds 1] [--repeats 3] [--backends local ray] [--workers 1 2]``
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from marketsim.lab.backends import available_cores
from marketsim.lab.tournament import Tournament, run_tournament


def tournament(horizon: int | None, train_episodes: int, seeds: int) -> Tournament:
    return Tournament.from_dict(
        {
            "name": "bench_cup",
            "market": {"profile": "beijing", "horizon": horizon},
            "entrants": {
                "always": {"agent": "always_accept"},
                "threshold": {"agent": "threshold"},
                "fixed_low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
                "pi": {
                    "agent": "pi_ddpg",
                    "train_episodes": train_episodes,
                    "params": {"noise_decay_episodes": train_episodes},
                },
            },
            "seats": ["platform_1", "platform_5"],
            "backgrounds": {"fixed_low": "fixed_low"},
            "seeds": list(range(seeds)),
            "eval_episodes": 3,
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=None, help="intervals (default: 96)")
    parser.add_argument("--train-episodes", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--backends", nargs="+", default=["local", "ray"])
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    cup = tournament(args.horizon, args.train_episodes, args.seeds)
    backends = [b for b in args.backends if b != "ray" or importlib.util.find_spec("ray")]
    if len(backends) < len(args.backends):
        print("ray is not installed: skipping the ray backend (pip install 'marketsim[ray]')")
    print(
        f"{len(cup.matches())} matches ({len(cup.learners)} learning entrant, "
        f"{args.train_episodes} training days of {args.horizon or 96} intervals); "
        f"{available_cores()} cores, load {os.getloadavg()[0]:.1f}, "
        f"{platform.processor() or platform.machine()}"
    )
    times: dict[tuple[str, int], list[float]] = {}
    texts: dict[tuple[str, int, int], str] = {}
    with tempfile.TemporaryDirectory(prefix="bench-tournament-") as scratch:
        for repeat in range(args.repeats):
            for backend in backends:
                for workers in args.workers:
                    out = Path(scratch) / f"{backend}-{workers}-{repeat}"
                    load = os.getloadavg()[0]
                    start = time.perf_counter()
                    run_tournament(
                        cup, out, backend=backend, workers=workers, progress=False, report=False
                    )
                    elapsed = time.perf_counter() - start
                    times.setdefault((backend, workers), []).append(elapsed)
                    texts[(backend, workers, repeat)] = (out / "results.csv").read_text()
                    print(
                        f"  run {repeat + 1}: {backend:5s} {workers} worker(s): {elapsed:6.1f} s"
                        f"  (load before: {load:.1f})",
                        flush=True,
                    )
    identical = len(set(texts.values())) == 1
    print(f"results.csv identical across all runs: {identical}")

    print("\n| backend | workers | wall time, median (range) | speed-up vs 1 worker |")
    print("|---|---:|---:|---:|")
    for backend in backends:
        one = statistics.median(times[(backend, min(args.workers))])
        for workers in args.workers:
            runs = times[(backend, workers)]
            t = statistics.median(runs)
            print(
                f"| {backend} | {workers} | {t:.1f} s ({min(runs):.1f}-{max(runs):.1f}) "
                f"| {one / t:.2f}x |"
            )
    if not identical:
        raise SystemExit("results differ between backends or worker counts")


if __name__ == "__main__":
    main()
