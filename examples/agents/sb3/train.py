"""Train the SAC model this kit enters (``agent.yaml``): Stable-Baselines3's SAC on one
platform's seat of a scenario, the other platforms playing the scenario's policies, saved as
``model.zip`` beside this file.

    python examples/agents/sb3/train.py                  # 1,920 steps (20 days): ~1 min of CPU
    python examples/agents/sb3/train.py --steps 9600     # 100 days: ~5 min of CPU
    python examples/agents/sb3/train.py --scenario scenarios/threshold.yaml --platform platform_2

Without ``--scenario`` the market is the paper's (``beijing``, every rival at a ratio of 0.3,
as in ``scenarios/five_platforms.yaml``), so the kit trains wherever it is copied.

The env is ``marketsim.SingleAgentMarketEnv``: its observation, action and reward are the
platform's ``MarketEnv`` ones, so the model plays the seat as it is (``agent: sb3``). Time:
the default budget took 60 s of CPU (136 s of wall clock on a shared, busy 2-core machine),
with one torch thread; it grows linearly with ``--steps`` (SAC updates once per step, which
takes most of it). The zip is about 2 MB, so it is not in the repository. ``--steps`` is the
budget in intervals (a day has 96 unless ``--horizon`` cuts it). The net is SB3's MlpPolicy
with ``net_arch [64, 64]``; ``gamma`` is the scenario learner's (0.5: a short horizon learns
this market, ``docs/training.md``).

Needs Stable-Baselines3: ``pip install 'marketsim[sb3]'``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# Without --scenario: the paper's market (beijing), every rival turning the option on for 30%
# of its idle drivers, as in scenarios/five_platforms.yaml.
RIVALS = {"default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=None, help="default: beijing, rivals at 0.3")
    parser.add_argument("--platform", default="platform_1", help="the seat it trains in")
    parser.add_argument("--steps", type=int, default=1920, help="intervals of training")
    parser.add_argument("--horizon", type=int, default=None, help="intervals per day")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gamma", type=float, default=0.5)
    parser.add_argument("--out", type=Path, default=HERE / "model.zip")
    args = parser.parse_args(argv)
    try:
        import torch
        from stable_baselines3 import SAC
    except ImportError:
        sys.exit("train.py: needs Stable-Baselines3: pip install 'marketsim[sb3]'")
    from marketsim import SingleAgentMarketEnv
    from marketsim.lab.scenario import Scenario

    torch.set_num_threads(1)  # a small net: one thread is fastest (docs/training.md)
    scenario = args.scenario or Scenario.from_dict({"name": "train", "platforms": RIVALS})
    overrides = {} if args.horizon is None else {"horizon": args.horizon}
    env = SingleAgentMarketEnv(scenario, args.platform, **overrides)
    env.reset(seed=args.seed)
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [64, 64]},
        gamma=args.gamma,
        learning_starts=min(100, args.steps),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    model.save(args.out)
    print(f"trained SAC for {args.steps} steps in {time.perf_counter() - start:.0f} s: {args.out}")


if __name__ == "__main__":
    main()
