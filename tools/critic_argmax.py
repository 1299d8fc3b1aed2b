"""Is it the actor or the critic? A trained learner's critic played by its own argmax.

A DDPG or pi-DDPG learner acts with its actor (and pi-DDPG's refiner, a few gradient steps on
the critic). If the policy falls short of what a simple per-cell model finds, either the critic
does not know the better ratios or the actor does not find them. This tool tells the two apart:
it restores a run's newest checkpoint and plays, in the learner's seat against the run's other
platforms, on the run's evaluation days (``evaluation_seed``, paired):

- ``trained``: the checkpoint as ``marketsim evaluate`` plays it (actor, refiner);
- ``argmax``: the same critic, the action chosen by search (``agents.refiner.grid_search``,
  what pi-DDPG's ``refiner: grid`` does): starting from the actor's action, ``--sweeps``
  rounds in which every cell tries each ratio of a grid of ``--grid`` points with the other
  cells held, all cells then moving to their best ratio together; a round is kept only if the
  critic's Q of the whole action rose;
- ``always_accept``, the baseline.

If ``argmax`` beats ``trained``, the critic knew better than the actor; if not, the critic
is the limit.

    .venv/bin/python tools/critic_argmax.py RUN_DIR                 # 10 days, grid 11, 3 sweeps
    .venv/bin/python tools/critic_argmax.py RUN_DIR --days 5 --grid 21
"""

from __future__ import annotations

import argparse
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import agents  # noqa: E402
from agents.refiner import critic_argmax  # noqa: E402
from marketsim.lab.checkpoints import list_checkpoints, newest_checkpoint  # noqa: E402
from marketsim.lab.engine import Lineup  # noqa: E402
from marketsim.lab.evaluation import evaluate  # noqa: E402
from marketsim.lab.lineup import load_checked  # noqa: E402
from marketsim.lab.rundir import CONFIG_FILE  # noqa: E402
from marketsim.lab.scenario import load_scenario, make_env  # noqa: E402
from marketsim.lab.seeding import evaluation_seed  # noqa: E402
from marketsim.lab.stats import paired_difference  # noqa: E402


def argmax_decision(points: int, sweeps: int):
    """A ``decision`` for a DDPG learner: ``agents.refiner.critic_argmax`` from the actor's
    action (the search pi-DDPG's ``refiner: grid`` makes)."""

    def decision(self: Any, history: torch.Tensor) -> dict[str, torch.Tensor]:
        encoding = self.critic.encode(history)
        action = self._actor_action(history, encoding)
        result = critic_argmax(self.critic, encoding, action, points, sweeps)
        return {"action": result.action, "q_actor": result.q_after}

    return decision


def compare(
    run_dir: Path,
    days: int = 10,
    grid: int = 11,
    sweeps: int = 3,
    episodes: int | None = None,
) -> dict[str, dict[str, float]]:
    """Play ``trained``, ``argmax`` and ``always_accept`` in the run's first learning seat on
    its first ``days`` evaluation days, from the checkpoint after ``episodes`` days (default:
    the newest); each policy's mean revenue and its paired gain over always_accept (mean, 95%
    interval, days won)."""
    scenario = load_scenario(run_dir / CONFIG_FILE)
    if episodes is None:
        checkpoint = newest_checkpoint(run_dir)
    else:
        found = [c for c in list_checkpoints(run_dir) if c.episodes == episodes]
        checkpoint = found[0] if found else None
    if checkpoint is None:
        raise SystemExit(
            f"{run_dir}: no checkpoint" + (f" after {episodes} days" if episodes else "")
        )
    torch.set_num_threads(1)
    env = make_env(scenario)
    seat = scenario.learners[0] if scenario.learners else scenario.focal
    lineup = {
        p: load_checked(checkpoint.path / p, scenario.platforms[p].agent, env, p)
        for p in env.possible_agents
    }
    searcher = load_checked(checkpoint.path / seat, scenario.platforms[seat].agent, env, seat)
    if not hasattr(searcher, "critic"):
        raise SystemExit(f"{run_dir}: {seat} is a {searcher.kind}, not a learner with a critic")
    searcher.decision = types.MethodType(argmax_decision(grid, sweeps), searcher)
    always = agents.make("always_accept", env=env, platform=seat)
    background = Lineup(env, lineup, scenario.focal)
    seeds = [evaluation_seed(scenario.seed, d) for d in range(days)]
    revenue = {
        label: [row["revenue"] for row in evaluate(agent, seat, background, seeds)]
        for label, agent in (("trained", lineup[seat]), ("argmax", searcher), ("always", always))
    }
    out = {"checkpoint_episodes": {"value": float(checkpoint.episodes)}}
    base = float(np.mean(revenue["always"]))
    for label in ("trained", "argmax"):
        vs = paired_difference(revenue[label], revenue["always"])
        out[label] = {
            "revenue": float(np.mean(revenue[label])),
            "pct": 100 * vs.mean / base,
            "low_pct": 100 * vs.low / base,
            "high_pct": 100 * vs.high / base,
            "wins": float(vs.wins),
        }
    vs = paired_difference(revenue["argmax"], revenue["trained"])
    out["argmax_minus_trained"] = {"pct": 100 * vs.mean / base, "low_pct": 100 * vs.low / base,
                                   "high_pct": 100 * vs.high / base}  # fmt: skip
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--days", type=int, default=10, help="evaluation days (default 10)")
    parser.add_argument("--grid", type=int, default=11, help="ratios per cell (default 11)")
    parser.add_argument("--sweeps", type=int, default=3, help="search rounds (default 3)")
    parser.add_argument(
        "--checkpoint", type=int, default=None, help="its episodes (default newest)"
    )
    args = parser.parse_args(argv)
    if args.days < 2 or args.grid < 2 or args.sweeps < 1:
        parser.error("--days and --grid must be >= 2, --sweeps >= 1")
    result = compare(args.run_dir, args.days, args.grid, args.sweeps, args.checkpoint)
    episodes = int(result["checkpoint_episodes"]["value"])
    print(f"{args.run_dir}: checkpoint after {episodes} days, {args.days} evaluation days")
    for label in ("trained", "argmax"):
        r = result[label]
        print(
            f"  {label:8s} vs always_accept: {r['pct']:+.2f}% "
            f"[{r['low_pct']:+.2f}%, {r['high_pct']:+.2f}%], {int(r['wins'])}/{args.days} days"
        )
    d = result["argmax_minus_trained"]
    print(f"  argmax - trained: {d['pct']:+.2f} points [{d['low_pct']:+.2f}, {d['high_pct']:+.2f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
