"""Wall time of a tournament of process bots against the same tournament of the in-process
rules they mirror.

The bots are the starter kits ``examples/agents/python_bot`` and ``examples/agents/node_bot``
(both the threshold rule, as ``agent: process`` entrants; the Python kit twice where node is
absent); the in-process tournament has two ``threshold`` entrants in their place. Each is 2
entrants x 1 seat x 1 background (fixed_ratio 0.3) x ``--seeds`` seeds, ``--eval-days``
greedy days per match on the default market (96 intervals unless ``--horizon``), on
``--workers`` (one) of the local backend, after one untimed run of each; the time includes
the workers' start, every bot's start (in bubblewrap where installed) and ``results.csv``,
not the report. The two run in turn, ``--repeats`` times; the table gives each one's median
and the ratio of the medians, and the goal is judged on the median of each repeat's pair
ratio (the pair runs back to back, so the machine's load drifts least between them). Every
run's focal and background revenue is compared with the rules' (a
fault would show: the fallback, always_accept, plays another policy).

Usage: ``.venv/bin/python benchmarks/bench_process_tournament.py [--seeds 2] [--eval-days 5]
[--repeats 3] [--horizon 96] [--workers 1]``
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import yaml

from agents import sandbox
from marketsim.lab.tournament import Tournament, run_tournament

KITS = Path(__file__).resolve().parent.parent / "examples" / "agents"


def entrants(process: bool) -> dict[str, dict]:
    second = "node_bot" if shutil.which("node") else "python_bot"
    if not process:
        return {"first": {"agent": "threshold"}, "second": {"agent": "threshold"}}
    return {name: kit_entrant(kit) for name, kit in (("first", "python_bot"), ("second", second))}


def kit_entrant(kit: str) -> dict:
    """A kit's ``agent.yaml`` as an entrant, its folder made absolute."""
    spec = yaml.safe_load((KITS / kit / "agent.yaml").read_text())
    spec["params"] = {**spec["params"], "cwd": str(KITS / kit)}
    return spec


def tournament(process: bool, horizon: int | None, seeds: int, days: int) -> Tournament:
    return Tournament.from_dict(
        {
            "name": "bench_process_cup",
            "market": {"profile": "beijing", "horizon": horizon},
            "entrants": entrants(process),
            "seats": ["platform_1"],
            "backgrounds": {"low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}},
            "seeds": list(range(seeds)),
            "eval_episodes": days,
        }
    )


def rewards(path: Path) -> list[str]:
    """Each day's focal and background revenue in ``results.csv``, to 2 decimals."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [f"{float(r['focal_revenue']):.2f}/{float(r['background_revenue']):.2f}" for r in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--eval-days", type=int, default=5)  # a tournament's default
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=1, help="matches at once")
    args = parser.parse_args()
    warnings.simplefilter("ignore", sandbox.UnsandboxedWarning)
    cups = {
        "in-process rules": tournament(False, args.horizon, args.seeds, args.eval_days),
        "process bots": tournament(True, args.horizon, args.seeds, args.eval_days),
    }
    print(
        f"{len(cups['process bots'].matches())} matches of {args.eval_days} days of "
        f"{args.horizon or 96} intervals; second bot: {entrants(True)['second']['params']}; "
        f"bwrap: {sandbox.find_bwrap()}; {os.cpu_count()} cores"
    )
    times: dict[str, list[float]] = {name: [] for name in cups}
    results: dict[str, list[list[str]]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-process-cup-") as scratch:
        for name, cup in cups.items():  # warm-up, not timed: numba's compiled matcher cache
            warm = Path(scratch) / f"warm-{name[:5]}"
            run_tournament(cup, warm, workers=args.workers, progress=False, report=False)
        for repeat in range(args.repeats):
            for name, cup in cups.items():
                out = Path(scratch) / f"{name.replace(' ', '_')}-{repeat}"
                load = os.getloadavg()[0]
                start = time.perf_counter()
                run_tournament(cup, out, workers=args.workers, progress=False, report=False)
                elapsed = time.perf_counter() - start
                times[name].append(elapsed)
                results.setdefault(name, []).append(rewards(out / "results.csv"))
                print(f"  run {repeat + 1}: {name:16s} {elapsed:6.2f} s (load before {load:.1f})")
    rules = statistics.median(times["in-process rules"])
    print("\n| tournament | wall time, median (range) | vs in-process |")
    print("|---|---:|---:|")
    for name, runs in times.items():
        t = statistics.median(runs)
        print(f"| {name} | {t:.2f} s ({min(runs):.2f}-{max(runs):.2f}) | {t / rules:.2f}x |")
    rules_results = results["in-process rules"][0]
    same = all(r == rules_results for runs in results.values() for r in runs)
    print(f"\nfocal and background revenue equal to the rules' in every run (2 decimals): {same}")
    # each repeat's pair ran back to back: their ratio is the least disturbed by the machine's
    # load drifting between repeats
    pairs = [b / r for r, b in zip(times["in-process rules"], times["process bots"], strict=True)]
    ratio = statistics.median(pairs)
    print(
        f"ratio of each repeat's pair: {', '.join(f'{x:.2f}' for x in pairs)}; median {ratio:.2f}x"
    )
    print(f"goal (at most 1.5x the in-process wall time): {'met' if ratio <= 1.5 else 'NOT met'}")


if __name__ == "__main__":
    main()
