"""The act round trip of a process agent (``agent: process``) on the default market.

One act is: the observation (12 x 7 x 7 float32) encoded and written to the bot's stdin, the
bot's answer (37 ratios) read from its stdout, parsed and checked (``agents.process``). The
bots are the Python starter kit (``examples/agents/python_bot``: the threshold rule,
standard library only), an always-accept bot (``tests/bots/mirror.py``) and, where node
is installed, the Node kit (``examples/agents/node_bot``), in bubblewrap
where it is installed and without it; the baseline is an in-process ``always_accept`` act.
Observations are those of a real day of the default market (96 intervals, always_accept
everywhere), cycled. Each configuration runs ``--runs`` times (a fresh bot each run) of
``--acts`` acts; the table gives the median and the 90th percentile of all its acts, the
spread of the runs' medians, the ratio of the median to the in-process act's, and the
median start (``start()``: from the spawn to the bot's ``ready``, timed apart from the
acts). It prints a Markdown table for ``docs/performance.md``.

Usage: ``.venv/bin/python benchmarks/bench_process.py [--acts 2000] [--runs 5]``
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
import yaml

import agents
from agents import sandbox
from marketsim.env import MarketEnv

ROOT = Path(__file__).resolve().parent.parent
SEAT = "platform_1"
KITS = ROOT / "examples" / "agents"


def kit_command(kit: str) -> list[str]:
    """The command of a kit's ``agent.yaml``."""
    return yaml.safe_load((KITS / kit / "agent.yaml").read_text())["params"]["command"]


BOTS = {
    "python_bot kit (threshold rule)": (KITS / "python_bot", kit_command("python_bot")),
    "always-accept bot": (ROOT / "tests/bots", ["python", "mirror.py"]),
}
if shutil.which("node"):
    BOTS["node_bot kit (threshold rule)"] = (KITS / "node_bot", kit_command("node_bot"))


def day_observations(env: MarketEnv) -> list[np.ndarray]:
    """SEAT's observations over one day, everyone always accepting."""
    obs, _ = env.reset(seed=0)
    ones = {p: np.ones(env.action_space(p).shape, np.float32) for p in env.possible_agents}
    seen = []
    while env.agents:
        seen.append(obs[SEAT])
        obs, *_ = env.step(ones)
    return seen


def timed_acts(agent: agents.Agent, pool: list[np.ndarray], acts: int) -> np.ndarray:
    """Seconds of each of ``acts`` acts, the day's observations cycled (a day per 96)."""
    out = np.empty(acts)
    for k in range(acts):
        if k % len(pool) == 0:
            agent.begin_episode()
        obs = pool[k % len(pool)]
        start = time.perf_counter()
        agent.act(obs)
        out[k] = time.perf_counter() - start
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--acts", type=int, default=2000)
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()

    env = MarketEnv()
    pool = day_observations(env)
    modes = ["required", "off"] if shutil.which("bwrap") else ["off"]
    print(
        f"default market: obs {env.observation_space(SEAT).shape}, {env.grid.n_cells} cells; "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
        f"{platform.processor() or platform.machine()}; bwrap: {shutil.which('bwrap')}"
    )
    baseline = agents.make("always_accept", env=env, platform=SEAT)
    rows = [("in-process always_accept", "-", [timed_acts(baseline, pool, args.acts)], [])]
    for name, (folder, command) in BOTS.items():
        for mode in modes:
            runs, starts = [], []
            for _ in range(args.runs):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", sandbox.UnsandboxedWarning)
                    agent = agents.make(
                        "process",
                        env=env,
                        platform=SEAT,
                        command=command,
                        cwd=str(folder),
                        sandbox=mode,
                    )
                    began = time.perf_counter()
                    agent.start()
                    starts.append(time.perf_counter() - began)
                runs.append(timed_acts(agent, pool, args.acts))
                faults = agent.pop_faults()
                agent.close()
                if faults:
                    raise SystemExit(f"{name}: faults {faults}")
            rows.append((name, "bwrap" if mode == "required" else "none", runs, starts))
            print(f"  {name}, sandbox {rows[-1][1]}: done", flush=True)

    base = float(np.median(rows[0][2][0]))
    print("\n| agent | sandbox | median | p90 | run medians | vs in-process | start (median) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for name, box, runs, starts in rows:
        every = np.concatenate(runs)
        median, p90 = float(np.median(every)), float(np.percentile(every, 90))
        medians = [float(np.median(r)) for r in runs]
        spread = f"{min(medians) * 1e6:.0f}-{max(medians) * 1e6:.0f} us"
        start = f"{statistics.median(starts) * 1e3:.0f} ms" if starts else "-"
        print(
            f"| {name} | {box} | {median * 1e6:.1f} us | {p90 * 1e6:.1f} us | {spread} "
            f"| {median / base:.0f}x | {start} |"
        )
    kit = statistics.median(np.median(r) for r in rows[1][2])
    verdict = "met" if kit <= 0.5e-3 else "NOT met"
    print(f"\ngoal (median act round trip <= 0.5 ms, the Python kit): {verdict}")


if __name__ == "__main__":
    main()
