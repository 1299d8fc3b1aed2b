"""Where a trained policy refuses Discount Express orders: its greedy ratio by ring and hour.

    .venv/bin/python tools/policy_structure.py RUN_DIR                # 3 days, seeds 7000-7002
    .venv/bin/python tools/policy_structure.py RUN_DIR --days 5 --platform platform_2

Plays the run's newest checkpoint greedily (every platform as checkpointed, no exploration)
on ``--days`` evaluation days of root seed 7000 (never a training or ``marketsim evaluate``
day of a run with another seed), and prints the platform's mean ratio per ring of cells
(0: the centre) over the whole day and in four blocks of hours: the morning peak (7-9 h),
midday (11-14 h), the evening peak (17-20 h) and the night (1-5 h). The paper's claim is a
policy that refuses in the centre at the peaks and accepts in the periphery and at night.
The run report's heatmaps draw the same policy over training.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import agents  # noqa: E402
from marketsim.lab.checkpoints import newest_checkpoint  # noqa: E402
from marketsim.lab.engine import Lineup, play_day  # noqa: E402
from marketsim.lab.rundir import CONFIG_FILE  # noqa: E402
from marketsim.lab.scenario import load_scenario, make_env  # noqa: E402
from marketsim.lab.seeding import evaluation_seed  # noqa: E402

ROOT_SEED = 7000
BLOCKS = {"7-9 h": (7, 9), "11-14 h": (11, 14), "17-20 h": (17, 20), "1-5 h": (1, 5)}


def greedy_ratios(run_dir: Path, platform: str | None, days: int) -> tuple[np.ndarray, Any]:
    """(T, n) mean ratio of ``platform`` (default: the focal one) over ``days`` greedy days,
    and the env."""
    scenario = load_scenario(run_dir / CONFIG_FILE)
    checkpoint = newest_checkpoint(run_dir)
    if checkpoint is None:
        raise SystemExit(f"no checkpoint in {run_dir}")
    env = make_env(scenario)
    seat = platform or scenario.focal
    if seat not in env.possible_agents:
        raise SystemExit(f"unknown platform {seat!r}; platforms: {', '.join(env.possible_agents)}")
    players = {p: agents.load(checkpoint.path / p) for p in env.possible_agents}
    k = env.possible_agents.index(seat)
    total = np.zeros((env.horizon, env.grid.n_cells))
    lineup = Lineup(env, players, seat)

    def add(actions: list[dict[str, np.ndarray]]) -> None:
        total[env.t] += actions[0][env.possible_agents[k]]  # env.t: the interval about to play

    for day in range(days):
        play_day(lineup, [evaluation_seed(ROOT_SEED, day)], after_act=add)
    return total / days, env


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--platform", default=None, help="default: the scenario's focal one")
    parser.add_argument("--days", type=int, default=3)
    args = parser.parse_args(argv)
    if args.days < 1:
        parser.error("--days must be >= 1")
    ratio, env = greedy_ratios(args.run_dir, args.platform, args.days)
    per_hour = env.horizon * env.interval_minutes / 60.0
    hour = np.arange(env.horizon) * env.interval_minutes / 60.0
    ring = env.grid.ring
    print(f"mean greedy ratio, {args.days} days of root seed {ROOT_SEED} ({per_hour:g} h a day)")
    print("ring  cells   day  " + "".join(f"{name:>9}" for name in BLOCKS))
    for r in range(int(ring.max()) + 1):
        cells = ring == r
        line = f"{r:>4}  {int(cells.sum()):>5}  {ratio[:, cells].mean():.2f}  "
        for lo, hi in BLOCKS.values():
            t = (hour >= lo) & (hour < hi)
            line += f"{ratio[t][:, cells].mean():>9.2f}" if t.any() else f"{'':>9}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
