"""Speed of ``MarketEnv.step`` on the default market: one code revision against another.

    .venv/bin/python benchmarks/ab_env.py --base REV [--new REV] [--reps 11] [--days 20]
    .venv/bin/python benchmarks/ab_env.py --base REV --same-outputs [--days 15]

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

``--same-outputs`` times nothing: it checks that a change to the step left its outputs bit for
bit as they were. Each revision plays ``--days`` days of several markets (the default with
actions 0.3, 1.0, 0.0 and random ratios per cell, the default with a patience of 3 intervals,
``beijing_sparse``, a radius-6 synthetic city) and hashes every observation, reward,
termination, truncation and info (numbers by their bytes, the rest by ``repr``, with their
types) with SHA-256; the two digests must agree.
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


# Runs in the tree it checks: prints one SHA-256 of all the outputs of --days days.
DIGEST_WORKER = """
import hashlib, sys
import numpy as np
from marketsim import MarketEnv
from marketsim.core.profiles import synthetic_profile

days = int(sys.argv[1])
digest = hashlib.sha256()


def feed(value):
    digest.update(type(value).__name__.encode())
    if isinstance(value, dict):
        for key in sorted(value, key=str):
            feed(key)
            feed(value[key])
    elif isinstance(value, (list, tuple)):
        for item in value:
            feed(item)
    elif isinstance(value, np.ndarray):
        digest.update(str(value.dtype).encode() + str(value.shape).encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, np.generic):
        digest.update(value.tobytes())
    else:
        digest.update(repr(value).encode())


def play(env, actions, seed):
    rng = np.random.default_rng(seed + 7)
    feed(env.reset(seed=seed))
    while env.agents:
        if actions == "random":
            act = {a: rng.random(env.grid.n_cells).astype(np.float32) for a in env.agents}
        else:
            act = {a: np.full(env.grid.n_cells, actions, dtype=np.float32) for a in env.agents}
        feed(env.step(act))


markets = [
    (MarketEnv(), (0.3, 1.0, 0.0, "random")),
    (MarketEnv(patience=3), (0.3, "random")),
    (MarketEnv(profile="beijing_sparse"), (0.3, "random")),
    (MarketEnv(profile=synthetic_profile(radius=6)), (0.3, "random")),
]
for env, choices in markets:
    for day in range(days):
        for actions in choices:
            play(env, actions, day)
print(digest.hexdigest())
"""


def digest(tree: Path, days: int) -> str:
    """The SHA-256 of ``DIGEST_WORKER``'s outputs with the code of ``tree``."""
    return subprocess.run(
        [sys.executable, "-c", DIGEST_WORKER, str(days)],
        cwd=tree,
        env=dict(os.environ, PYTHONPATH=str(tree)),
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()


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
    parser.add_argument(
        "--days",
        type=int,
        help="days per side per repetition (default 20; "
        "with --same-outputs, days per market and action, default 15)",
    )
    parser.add_argument(
        "--same-outputs",
        action="store_true",
        help="check that both revisions give the same outputs, bit for bit",
    )
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        base = export(args.base, Path(tmp) / "base")
        new = export(args.new, Path(tmp) / "new") if args.new else ROOT
        if args.same_outputs:
            days = args.days or 15
            digests = {side: digest(tree, days) for side, tree in (("base", base), ("new", new))}
            for side, value in digests.items():
                print(f"{side}: {value}")
            same = digests["base"] == digests["new"]
            print(
                f"{days} days per market and action: outputs " + ("identical" if same else "DIFFER")
            )
            sys.exit(0 if same else 1)
        args.days = args.days or 20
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
