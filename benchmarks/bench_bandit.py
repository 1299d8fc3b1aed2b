"""What ``cell_bandit`` costs on the default market: its act, its observe and its daily refit.

A bandit learns for ``--days`` days through ``MarketEnv`` (platform 1, rivals at 0.3), each
act, observe and end-of-day refit timed apart; the market's own step is timed too, to put
them in proportion. Prints medians (and the 90th percentile) per call. The issue's goal is
a day's refit well under a second.

Usage: ``.venv/bin/python benchmarks/bench_bandit.py [--days 20]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import agents
from marketsim.env import MarketEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--days", type=int, default=20)
    args = parser.parse_args()
    env = MarketEnv("beijing")
    me = env.possible_agents[0]
    agent = agents.make("cell_bandit", env=env, platform=me, seed=0)
    rival = np.full(env.grid.n_cells, 0.3, np.float32)
    times: dict[str, list[float]] = {"act": [], "observe": [], "env.step": [], "refit": []}
    clock = time.perf_counter
    for day in range(args.days):
        obs, _ = env.reset(seed=day)
        agent.begin_episode()
        while env.agents:
            t0 = clock()
            action = agent.act(obs[me], explore=True)
            t1 = clock()
            nxt, rewards, _, _, infos = env.step({**dict.fromkeys(env.agents, rival), me: action})
            t2 = clock()
            agent.observe(obs[me], action, rewards[me], nxt[me], False, False,
                          infos[me]["revenue_by_cell"])  # fmt: skip
            t3 = clock()
            times["act"].append(t1 - t0)
            times["env.step"].append(t2 - t1)
            times["observe"].append(t3 - t2)
            obs = nxt
        t0 = clock()
        agent.end_episode()
        times["refit"].append(clock() - t0)
    load = os.getloadavg()[0]
    print(
        f"cell_bandit on beijing, {args.days} days of 96 intervals, {len(agent.arms)} arms, "
        f"{agent.features.n_features} features; load average {load:.1f} on {os.cpu_count()} cores"
    )
    print("\n| call | median | p90 | calls |\n|---|---:|---:|---:|")
    for name, values in times.items():
        ms = 1000 * np.asarray(values)
        print(f"| {name} | {np.median(ms):.3f} ms | {np.percentile(ms, 90):.3f} ms | {len(ms)} |")


if __name__ == "__main__":
    main()
