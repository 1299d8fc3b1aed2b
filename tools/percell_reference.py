"""The per-cell reference: what a simple per-cell model finds in this market, offline.

A diagnostic, not an entrant: the offline version of the shipped ``cell_bandit``
(``agents/bandit.py``). It plays ``--fit-days`` days on which the focal platform
(``platform_1``; the others at 0.3) sets a uniformly random ratio from the bandit's arms in
every cell and interval, fits the bandit's model once on them (a ridge regression per arm of
each cell's own fares on what the platform observes of the cell), then plays it greedily on
the test days against always-accept, paired. A learner that assigns credit per cell should
reach it; one that does not is measured against it (``docs/training.md``, "The yardstick").

    .venv/bin/python tools/percell_reference.py                     # 100 random days, 20 test
    .venv/bin/python tools/percell_reference.py --fit-days 20 --test-seeds 0-9
    .venv/bin/python tools/percell_reference.py --profile beijing_sparse

Fit days are seeded 5000, 5001, ...; the test days (default 0-19) are other days. Until
2026-12-18 the reference was a regression linear in the features and quadratic in the ratio
(no interaction of the two beyond that); it earned +3.2% where this one earns +6.6%
(``docs/training.md``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))  # tune_threshold's seed parsing and figures of gain

from tune_threshold import gain_text, parse_seeds, seed_span  # noqa: E402

import agents  # noqa: E402
from agents.bandit import CellBandit  # noqa: E402
from marketsim.core.profiles import Profile  # noqa: E402
from marketsim.core.profiles import get as get_profile  # noqa: E402
from marketsim.env import MarketEnv  # noqa: E402
from marketsim.lab import facts  # noqa: E402

FOCAL = facts.FOCAL
FIT_SEED0 = 5000  # fit day k is seeded FIT_SEED0 + k: not a day the docs report on
AGENT_SEED = 9  # the random arms' generator


def fit(
    profile: str | Profile = "beijing",
    days: int = 100,
    seed0: int = FIT_SEED0,
    **params: Any,
) -> CellBandit:
    """A ``cell_bandit`` fitted on ``days`` days of uniformly random arms (``params``: its
    parameters; ``warmup_days`` is ``days``, so no day is played greedily)."""
    env = MarketEnv(get_profile(profile))
    me = env.possible_agents[FOCAL]
    agent = agents.make(
        "cell_bandit", env=env, platform=me, seed=AGENT_SEED, **{**params, "warmup_days": days}
    )
    rival = np.full(env.grid.n_cells, facts.RIVALS_RATIO, dtype=np.float32)
    for day in range(days):
        obs, _ = env.reset(seed=seed0 + day)
        agent.begin_episode()
        while env.agents:
            action = agent.act(obs[me], explore=True)
            nxt, rewards, _, _, infos = env.step({**dict.fromkeys(env.agents, rival), me: action})
            fares = infos[me]["revenue_by_cell"]
            agent.observe(obs[me], action, rewards[me], nxt[me], False, False, fares)
            obs = nxt
        agent.end_episode()
    return agent


def evaluate(
    reference: CellBandit, profile: str | Profile = "beijing", seeds: Sequence[int] = range(20)
) -> dict:
    """The greedy reference against always-accept on ``seeds``, paired (``facts.Paired``),
    with the two policies' day records."""
    prof = get_profile(profile)
    ref = [facts.focal_day(prof, reference, int(s)) for s in seeds]
    always = [facts.focal_day(prof, 1.0, int(s)) for s in seeds]
    gain = facts.paired([d["revenue"] for d in ref], [d["revenue"] for d in always])
    return {"paired": gain, "reference_days": ref, "always_days": always}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="beijing", help="built-in name or profile .npz")
    parser.add_argument("--fit-days", type=int, default=100, help="random-play days to fit on")
    parser.add_argument("--test-seeds", type=parse_seeds, default=list(range(20)))
    args = parser.parse_args(argv)
    if args.fit_days < 1:
        parser.error("--fit-days must be >= 1")
    start = time.time()
    reference = fit(args.profile, args.fit_days)
    fitted = time.time() - start
    result = evaluate(reference, args.profile, args.test_seeds)
    days = result["reference_days"]
    ratio = np.mean([d["ratio_t"] for d in days], axis=0)  # (T, n)
    ring = get_profile(args.profile).grid.ring
    per_hour = ratio.shape[0] // 24
    hourly = ratio.reshape(24, per_hour, -1).mean(axis=1)
    print(
        f"per-cell reference on {args.profile}: cell_bandit fitted on {args.fit_days} random "
        f"days ({reference.rows:,} cell-intervals, {fitted:.0f} s)"
    )
    print(f"greedy vs always-accept, {seed_span(args.test_seeds)}: {gain_text(result['paired'])}")
    for k in range(int(ring.max()) + 1):
        cells = ring == k
        print(
            f"  ring {k}: mean ratio {ratio[:, cells].mean():.2f}; 17:00-20:00 "
            f"{hourly[17:20, cells].mean():.2f}, 1:00-5:00 {hourly[1:5, cells].mean():.2f}"
        )
    print(f"({time.time() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
