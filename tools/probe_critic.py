"""Does the critic know what each cell's ratio does? A probe against the market's true effect.

At sampled decision times of greedy days, the probe copies the market (its generators
included, so every copy faces the same draws: common random numbers) and steps one copy with
the learner's action and one per cell with that cell's ratio moved by ``delta`` (down where it
would leave [0, 1]). The difference in the platform's reward over that interval, per unit of
ratio, is the cell's **true one-interval effect**; the critic's dQ/da for the same cell, at the
same state and action, is what the actor's gradient and the refiner follow. Over the cells
where the platform holds idle drivers (elsewhere the ratio changes nothing), the probe reports
how often the two agree in sign and how well they correlate.

The one-interval effect is not all of Q's derivative: moving a driver's option also changes
where drivers end up and who stays online, which the critic's discounted value includes. With
gamma 0.5 (the shipped scenarios) the interval itself carries most of the weight.

    .venv/bin/python tools/probe_critic.py RUN_DIR               # every checkpoint in the run
    .venv/bin/python tools/probe_critic.py RUN_DIR --days 5 --states 8 --delta 0.2

Probe days are seeded from 7000 on, apart from training (episode seeds) and evaluation days.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PROBE_SEED0 = 7000


@dataclass(frozen=True)
class Probe:
    """Per probed (state, cell) with idle drivers of the platform: the critic's dQ/da and the
    true one-interval effect, both in reward units per unit of ratio.

    Attributes:
        critic: dQ/da per (state, cell).
        effect: the market's finite-difference effect per (state, cell).
        states: decision times probed.
    """

    critic: np.ndarray
    effect: np.ndarray
    states: int

    @property
    def moved(self) -> np.ndarray:
        """The pairs where the ratio's change changed the reward at all."""
        return self.effect != 0.0

    @property
    def sign_agreement(self) -> float:
        """Share of the pairs with a nonzero effect where dQ/da has the effect's sign."""
        m = self.moved
        return (
            float(np.mean(np.sign(self.critic[m]) == np.sign(self.effect[m]))) if m.any() else 0.0
        )

    @property
    def correlation(self) -> float:
        """Pearson correlation of dQ/da and the effect over all probed pairs."""
        if self.critic.size < 2 or self.critic.std() == 0 or self.effect.std() == 0:
            return 0.0
        return float(np.corrcoef(self.critic, self.effect)[0, 1])


def true_effects(market, ratios: np.ndarray, platform: int, cells: np.ndarray, delta: float):
    """The platform's reward change per unit of ratio when each of ``cells`` moves by delta,
    on copies of ``market`` (which is left as it was)."""
    base = copy.deepcopy(market).step(ratios).revenue[platform]
    out = np.zeros(len(cells))
    for k, cell in enumerate(cells):
        moved = ratios.copy()
        step = delta if ratios[platform, cell] + delta <= 1.0 else -delta
        moved[platform, cell] += step
        out[k] = (copy.deepcopy(market).step(moved).revenue[platform] - base) / step
    return out


def probe(
    env,
    lineup: dict,
    platform: str,
    days: Sequence[int],
    states: int = 6,
    delta: float = 0.1,
) -> Probe:
    """Probe ``lineup[platform]``'s critic on greedy days of ``env``.

    Args:
        env: a ``MarketEnv``.
        lineup: every platform's agent (the others act greedily too).
        platform: the learner probed; it needs ``critic_gradient`` (``agents.DDPG``).
        days: the probe days' seeds.
        states: decision times per day, evenly spread over the day.
        delta: the ratio's change.
    """
    from marketsim.lab.engine import Lineup, play_day  # as probe_run's imports: after sys.path

    names = list(env.possible_agents)
    focal = names.index(platform)
    learner = lineup[platform]
    horizon = env.horizon
    times = set(np.linspace(0, horizon - 1, states + 2)[1:-1].round().astype(int).tolist())
    critic, effect = [], []
    probed = 0
    probed_lineup = Lineup(env, lineup, platform)

    def look(played: list[dict[str, np.ndarray]]) -> None:
        nonlocal probed
        actions = played[0]
        if env.market.t not in times:
            return
        ratios = np.clip(np.array([actions[a] for a in names], dtype=np.float64), 0, 1)
        idle = env.market.idle_counts()[focal].sum(axis=1)
        cells = np.flatnonzero(idle > 0)
        _, grad = learner.critic_gradient(actions[platform])
        critic.append(np.asarray(grad, dtype=np.float64).ravel()[cells])
        effect.append(true_effects(env.market, ratios, focal, cells, delta))
        probed += 1

    for seed in days:
        play_day(probed_lineup, [int(seed)], after_act=look)
        for agent in lineup.values():
            agent.end_episode()
    return Probe(np.concatenate(critic), np.concatenate(effect), probed)


def probe_run(run_dir: str | Path, days: Sequence[int], states: int, delta: float) -> list:
    """(episodes, platform, Probe) for every learning platform at every checkpoint of a run."""
    import agents
    from marketsim import load_scenario, make_env
    from marketsim.lab.checkpoints import list_checkpoints
    from marketsim.lab.rundir import CONFIG_FILE

    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_FILE).is_file():
        raise ValueError(f"{run_dir} is not a run folder (no {CONFIG_FILE})")
    scenario = load_scenario(run_dir / CONFIG_FILE)
    checkpoints = list_checkpoints(run_dir)
    if not checkpoints:
        raise ValueError(f"no checkpoint in {run_dir} to probe")
    env = make_env(scenario)
    out = []
    for ckpt in checkpoints:
        lineup = {p: agents.load(ckpt.path / p) for p in env.possible_agents}
        for platform in scenario.learners:
            out.append((ckpt.episodes, platform, probe(env, lineup, platform, days, states, delta)))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", help="a run folder (marketsim run --out DIR)")
    parser.add_argument("--days", type=int, default=3, help="probe days per checkpoint")
    parser.add_argument("--states", type=int, default=6, help="decision times per day")
    parser.add_argument("--delta", type=float, default=0.1, help="the ratio's change")
    args = parser.parse_args(argv)
    if args.days < 1 or args.states < 1 or not 0.0 < args.delta <= 1.0:
        parser.error("--days and --states must be >= 1 and --delta in (0, 1]")
    torch.set_num_threads(1)
    start = time.time()
    try:
        results = probe_run(
            args.run_dir, range(PROBE_SEED0, PROBE_SEED0 + args.days), args.states, args.delta
        )
    except ValueError as exc:
        parser.error(str(exc))
    print("episodes  platform     pairs  moved  effect > 0  dQ/da > 0  sign agreement  correlation")
    for episodes, platform, p in results:
        m = p.moved
        print(
            f"{episodes:>8}  {platform:<11}{p.critic.size:>6}  {m.mean():>5.0%}"
            f"  {np.mean(p.effect[m] > 0):>10.0%}  {np.mean(p.critic[m] > 0):>9.0%}"
            f"  {p.sign_agreement:>14.0%}  {p.correlation:>11.2f}"
        )
    print(
        f"({args.days} days x {args.states} states per checkpoint, delta {args.delta:g}; "
        f"moved: pairs whose reward changed; the shares > 0 are among those; "
        f"{time.time() - start:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
