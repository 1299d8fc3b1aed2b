"""Stable-Baselines3's SAC and TD3 on one platform's seat, against always-accept.

    .venv/bin/python benchmarks/bench_sb3.py                          # SAC and TD3, seeds 0-4
    .venv/bin/python benchmarks/bench_sb3.py --algos sac --seeds 0-1 --episodes 20

For each algorithm and training seed: SB3's ``MlpPolicy`` with its defaults (the observation
flattened, no normalisation) except ``gamma``, which is the scenario learner's (0.5 in
``scenarios/five_platforms.yaml``), is trained on ``SingleAgentMarketEnv`` for the scenario's
seat for ``--episodes`` days of 96 intervals (default: the scenario's ``training.episodes``, the
budget pi-DDPG gets in ``make run``), the rivals playing the scenario's rules. It is then
evaluated greedily (``predict(deterministic=True)``) on ``--eval-days`` fresh days beside
always-accept in the same seat, played as a scenario's ``agent: sb3`` plays a model
(``agents/sb3.py``), on the days ``marketsim evaluate`` would use for a run with that seed
(``evaluation_seed(seed, d)``), so the figures pair with the learners' runs of the same seeds.

Prints one row per run (gain over always-accept with its 95% interval, days won) and, per
algorithm, the mean gain over seeds with its t interval and the count of seeds above
always-accept; ``--json FILE`` writes the same, after every run, and a rerun with the same
``--json`` keeps the runs it holds (same scenario, budget and evaluation days) and runs the
rest, so a cut benchmark resumes. The training days of a run are SB3's: the env
is seeded once with the run's seed and later days follow from it, so they differ from
``marketsim run``'s training days (never from the evaluation days, which are spawned apart).

SB3 is a development dependency (``pip install -e .[dev]``; ``make test`` installs it).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import agents  # noqa: E402
from marketsim import schema  # noqa: E402
from marketsim.lab.engine import Lineup  # noqa: E402
from marketsim.lab.evaluation import BASELINE  # noqa: E402
from marketsim.lab.evaluation import evaluate as evaluate_seat  # noqa: E402
from marketsim.lab.lineup import agent_layout  # noqa: E402
from marketsim.lab.scenario import load_scenario  # noqa: E402
from marketsim.lab.seeding import evaluation_seed  # noqa: E402
from marketsim.lab.single import SingleAgentMarketEnv  # noqa: E402
from marketsim.lab.stats import paired_difference, t_quantile  # noqa: E402

ALGOS = ("sac", "td3")


def parse_seeds(text: str) -> list[int]:
    try:
        return schema.parse_seeds(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def train(algo: str, scenario: Any, seat: str, seed: int, intervals: int, gamma: float) -> Any:
    from stable_baselines3 import SAC, TD3

    env = SingleAgentMarketEnv(scenario, seat)
    env.reset(seed=seed)
    cls = {"sac": SAC, "td3": TD3}[algo]
    model = cls("MlpPolicy", env, gamma=gamma, seed=seed, verbose=0, device="cpu")
    model.learn(total_timesteps=intervals)
    return model


def evaluate(
    algo: str, model: Any, scenario: Any, seat: str, seed: int, days: int
) -> dict[str, Any]:
    """Greedy days of the model (``agent: sb3``, the kind a scenario enters a zip with) and
    of always-accept in ``seat``, the rivals as scenario."""
    single = SingleAgentMarketEnv(scenario, seat)  # the env and the rivals' rule agents
    env = single.market_env
    spaces = env.observation_space(seat), env.action_space(seat)
    baseline = agents.make(BASELINE, *spaces, layout=agent_layout(env))
    seated = agents.make("sb3", *spaces, layout=agent_layout(env), model=model, algo=algo.upper())
    background = Lineup(env, dict(single.background), scenario.focal)
    env_seeds = [evaluation_seed(seed, day) for day in range(days)]
    mine, base = (
        [row["revenue"] for row in evaluate_seat(agent, seat, background, env_seeds)]
        for agent in (seated, baseline)
    )
    diff = paired_difference(mine, base)
    level = statistics.fmean(base)
    return {
        "seed": seed,
        "revenue": statistics.fmean(mine),
        "always_accept": level,
        "gain": diff.mean,
        "gain_pct": 100 * diff.mean / level,
        "low_pct": 100 * diff.low / level,
        "high_pct": 100 * diff.high / level,
        "days_won": diff.wins,
        "days": days,
    }


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    gains = [r["gain_pct"] for r in rows]
    mean = statistics.fmean(gains)
    if len(gains) > 1:
        half = t_quantile(0.975, len(gains) - 1) * statistics.stdev(gains) / math.sqrt(len(gains))
    else:
        half = math.nan
    return {
        "seeds": len(gains),
        "mean_gain_pct": mean,
        "low_pct": mean - half,
        "high_pct": mean + half,
        "seeds_above": sum(r["gain"] > 0 for r in rows),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "five_platforms.yaml"))
    parser.add_argument("--algos", default="sac,td3", help="comma-separated: sac, td3")
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-4"))
    parser.add_argument("--episodes", type=int, default=None, help="training days per run")
    parser.add_argument("--eval-days", type=int, default=10)
    parser.add_argument("--gamma", type=float, default=None, help="default: the learner's")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    algos = [a.strip().lower() for a in args.algos.split(",") if a.strip()]
    unknown = sorted(set(algos) - set(ALGOS))
    if unknown:
        parser.error(f"unknown algorithm {unknown[0]!r}; known: {', '.join(ALGOS)}")
    torch.set_num_threads(args.threads)

    scenario = load_scenario(args.scenario)
    seat = scenario.learners[0] if scenario.learners else scenario.focal
    gamma = args.gamma
    if gamma is None:
        gamma = float(scenario.platforms[seat].params.get("gamma", 0.99))
    episodes = args.episodes or scenario.training.episodes
    intervals = episodes * int(SingleAgentMarketEnv(scenario, seat).market_env.horizon)
    print(
        f"{scenario.name}: seat {seat}, {episodes} training days ({intervals:,} intervals), "
        f"gamma {gamma}, {args.eval_days} evaluation days per seed"
    )
    results: dict[str, Any] = {"scenario": args.scenario, "episodes": episodes, "runs": {}}
    done: dict[tuple[str, int], dict[str, Any]] = {}
    if args.json and args.json.exists():  # resume: keep the runs of the same budget
        old = json.loads(args.json.read_text())
        if (old.get("scenario"), old.get("episodes")) == (args.scenario, episodes):
            for algo, run in old["runs"].items():
                for row in run["rows"]:
                    if row.get("days") == args.eval_days:
                        done[(algo, int(row["seed"]))] = row
    for algo in algos:
        rows = []
        for seed in args.seeds:
            if (algo, seed) in done:
                rows.append(done[(algo, seed)])
                print(f"{algo.upper():4} seed {seed}: from {args.json}", flush=True)
                continue
            start = time.perf_counter()
            model = train(algo, scenario, seat, seed, intervals, gamma)
            row = evaluate(algo, model, scenario, seat, seed, args.eval_days)
            row["seconds"] = time.perf_counter() - start
            rows.append(row)
            done[(algo, seed)] = row
            if args.json:
                _write(args.json, args.scenario, episodes, done)
            print(
                f"{algo.upper():4} seed {seed}: {row['gain']:+8.1f} ({row['gain_pct']:+.2f}%) "
                f"[{row['low_pct']:+.2f}%, {row['high_pct']:+.2f}%] vs always_accept, "
                f"{row['days_won']}/{row['days']} days won, {row['seconds']:.0f} s",
                flush=True,
            )
        s = summary(rows)
        results["runs"][algo] = {"rows": rows, "summary": s}
        print(
            f"{algo.upper():4} mean over {s['seeds']} seeds: {s['mean_gain_pct']:+.2f}% "
            f"[{s['low_pct']:+.2f}%, {s['high_pct']:+.2f}%], "
            f"{s['seeds_above']}/{s['seeds']} seeds above always_accept"
        )
    if args.json:
        for algo, run in results["runs"].items():
            for row in run["rows"]:
                done[(algo, int(row["seed"]))] = row
        _write(args.json, args.scenario, episodes, done, results["runs"])


def _write(
    path: Path,
    scenario: str,
    episodes: int,
    done: dict[tuple[str, int], dict[str, Any]],
    summaries: dict[str, Any] | None = None,
) -> None:
    """Every finished run (and the summaries, once there are any), written after each run so
    that a cut benchmark resumes with ``--json`` from where it stopped."""
    runs: dict[str, Any] = {}
    for (algo, _), row in sorted(done.items()):
        runs.setdefault(algo, {"rows": []})["rows"].append(row)
    for algo, run in (summaries or {}).items():
        runs[algo]["summary"] = run["summary"]
    data = {"scenario": scenario, "episodes": episodes, "runs": runs}
    path.write_text(json.dumps(data, indent=2) + "\n")


if __name__ == "__main__":
    main()
