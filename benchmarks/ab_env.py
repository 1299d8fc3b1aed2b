"""Speed of ``MarketEnv.step`` on the default market: one code revision against another.

    .venv/bin/python benchmarks/ab_env.py --base REV [--new REV] [--reps 11] [--days 20]

``--base`` and ``--new`` are git revisions of this repository; each is exported with
``git archive`` into a temporary folder (``--new`` defaults to the working tree as it is, with
uncommitted changes). Every repetition starts one fresh worker process per revision, each
importing its own tree, with a ``MarketEnv()`` and actions 0.3 everywhere (as ``bench_env.py``).
The two play the same days alternately, in ABBA order; a day's ``reset`` is not timed. Time is
process CPU time, not wall clock: on a shared machine the wall clock also counts the time a
worker waits for a core. A repetition's ratio is the median over its days of (base time / new
time); the script prints every repetition's and the median over repetitions. A revision against
itself gives about 1.00 (0.93-1.03 in 11 repetitions on the 2-core machine here), so ratios
within a few percent of 1 are noise.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs in the tree it times (its working directory comes first on sys.path).
WORKER = """
import sys, time
import numpy as np
from marketsim import MarketEnv

env = MarketEnv()
actions = {a: np.full(env.grid.n_cells, 0.3, dtype=np.float32) for a in env.possible_agents}


def day(seed):
    env.reset(seed=seed)
    steps, start = 0, time.process_time()
    while env.agents:
        env.step(actions)
        steps += 1
    return time.process_time() - start, steps


day(12345)  # warm up
for line in sys.stdin:
    print(*day(int(line)), flush=True)
"""


def export(rev: str, folder: Path) -> Path:
    """Extract the tree of revision ``rev`` into the new folder ``folder``."""
    folder.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


class Worker:
    """A process that plays whole days of the default market with one tree's code."""

    def __init__(self, tree: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", WORKER],
            cwd=tree,
            env=dict(os.environ, PYTHONPATH=str(tree)),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def day(self, seed: int) -> tuple[float, int]:
        """(CPU seconds, steps) of the day with this seed."""
        self.proc.stdin.write(f"{seed}\n")
        self.proc.stdin.flush()
        seconds, steps = self.proc.stdout.readline().split()
        return float(seconds), int(steps)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="git revision to compare against")
    parser.add_argument("--new", help="git revision (default: the working tree)")
    parser.add_argument("--reps", type=int, default=11, help="repetitions (fresh workers each)")
    parser.add_argument("--days", type=int, default=20, help="days per side per repetition")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        base = export(args.base, Path(tmp) / "base")
        new = export(args.new, Path(tmp) / "new") if args.new else ROOT
        ratios, base_us, new_us = [], [], []
        seed = 0
        for rep in range(args.reps):
            workers = {"base": Worker(base), "new": Worker(new)}
            seconds = {"base": 0.0, "new": 0.0}
            steps, day_ratios = 0, []
            for d in range(args.days):
                order = ("base", "new") if (rep * args.days + d) % 2 == 0 else ("new", "base")
                times = {}
                for side in order:
                    times[side], n = workers[side].day(seed)
                    seconds[side] += times[side]
                steps += n
                day_ratios.append(times["base"] / times["new"])
                seed += 1
            for worker in workers.values():
                worker.close()
            base_us.append(seconds["base"] / steps * 1e6)
            new_us.append(seconds["new"] / steps * 1e6)
            ratios.append(statistics.median(day_ratios))
            print(
                f"repetition {rep}: base {base_us[-1]:6.1f} us/step, new {new_us[-1]:6.1f} "
                f"us/step, base/new {ratios[-1]:.3f}",
                flush=True,
            )
    print(
        f"median of {args.reps} x {args.days} days: base {statistics.median(base_us):.1f} "
        f"us/step, new {statistics.median(new_us):.1f} us/step, base/new "
        f"{statistics.median(ratios):.3f} (min {min(ratios):.3f}, max {max(ratios):.3f})"
    )


if __name__ == "__main__":
    main()
