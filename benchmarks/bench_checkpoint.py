"""Time ``Agent.save`` and ``agents.load`` of a DDPG learner holding DAYS days of transitions.

    .venv/bin/python benchmarks/bench_checkpoint.py              # 100 days: 9,600 transitions
    .venv/bin/python benchmarks/bench_checkpoint.py --days 10 --repeats 3

The learner (default parameters, one torch thread) acts on the default market for DAYS days
with ``learning_starts`` above the budget, so its replay buffer and frame ring fill as in
training without the cost of updates (which a checkpoint does not depend on). Then the
checkpoint is written and read back ``--repeats`` times; the medians and the folder's size
are printed. Saving includes the manifest's SHA-256 of every file and loading its check.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch

import agents
from marketsim import MarketEnv
from marketsim.lab.engine import Lineup, play_day


def filled_learner(days: int) -> agents.Agent:
    env = MarketEnv()
    agent = agents.make("ddpg", env=env, platform="platform_1", seed=0, learning_starts=10**9)
    players = {
        p: agents.make("fixed_ratio", env=env, platform=p, ratio=0.3) for p in env.possible_agents
    }
    players["platform_1"] = agent
    lineup = Lineup(env, players, "platform_1", learners=("platform_1",))
    for day in range(days):
        play_day(lineup, [day], learn=True)  # explores and stores; no update before the budget
        agent.end_episode()
    return agent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent = filled_learner(args.days)
    saves, loads = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "agent"
        for _ in range(args.repeats):
            if path.exists():
                shutil.rmtree(path)
            start = time.perf_counter()
            agent.save(path)
            saves.append(time.perf_counter() - start)
            start = time.perf_counter()
            agents.load(path)
            loads.append(time.perf_counter() - start)
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    print(
        f"{len(agent.replay)} transitions: save {statistics.median(saves):.2f} s, "
        f"load {statistics.median(loads):.2f} s (medians of {args.repeats}), "
        f"{size / 1e6:.1f} MB"
    )


if __name__ == "__main__":
    main()
