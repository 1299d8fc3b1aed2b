"""The refiner's Q gain per decision at kept checkpoints, every K on the same critic and states.

``refiner_gains(run_dir, checkpoints=[10, 20], steps=[5, 10, 20])`` restores each listed
checkpoint of a run (written and kept by ``training.keep_checkpoints``), plays ``days`` fresh
days with every platform greedy, and at each decision of the focal pi-DDPG asks its critic for
Q of the actor's action and of that action refined with K steps, for every K
(``PiDDPG.refinement_at``). One row per (checkpoint, K, day, interval)::

    episode    the checkpoint's finished training episodes
    steps      K, the refinement steps
    day        0-based evaluation day (``evaluation_seed(seed, day)``: never a training day;
               the same days for every checkpoint)
    interval   0-based decision of the day
    q_actor    the critic's Q of the actor's action (reward units)
    q_refined  the critic's Q of the action refined with K steps
    gain       (q_refined - q_actor) / |q_actor|: the paper's percentage Q gain, q_refined /
               q_actor - 1 (section 6.3), as a ratio, its sign kept right where the critic's
               value is negative (an untrained critic's often is); NaN where q_actor is 0

The market is driven by the checkpoint's own greedy policy (refined with the K its training had
reached), so the states are those the policy of that stage of training visits; for a given
checkpoint every K is scored on the same states, actor's actions and critic.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from marketsim.lab.checkpoints import intact, list_checkpoints
from marketsim.lab.engine import Lineup, play_day, set_torch_threads
from marketsim.lab.faults import close_agents
from marketsim.lab.lineup import load_checked, trust
from marketsim.lab.rundir import CONFIG_FILE
from marketsim.lab.scenario import load_scenario, make_env
from marketsim.lab.seeding import evaluation_seed

COLUMNS = ("episode", "steps", "day", "interval", "q_actor", "q_refined", "gain")


class RefinerGainError(ValueError):
    """A run that cannot give refiner gains: no such checkpoint, or no refining learner."""


def refiner_gains(
    run_dir: str | Path,
    checkpoints: Sequence[int],
    steps: Sequence[int],
    *,
    days: int = 1,
    platform: str | None = None,
    seed: int | None = None,
    threads: int | None = None,
) -> pd.DataFrame:
    """The refiner's gain per decision at each checkpoint in ``checkpoints`` (module docstring).

    Args:
        run_dir: a run folder holding the checkpoints after those episode counts.
        checkpoints: finished training episodes of the checkpoints to score (e.g. 10, 20).
        steps: the refinement steps K to score at each, on the same states (e.g. 5, 10, 20).
        days: evaluation days played per checkpoint (>= 1).
        platform: the refining learner (default: the scenario's focal platform).
        seed: root seed of the days (default: the scenario's seed).
        threads: torch threads (default: each checkpoint's).

    Raises:
        RefinerGainError: a listed checkpoint is missing or damaged, or the platform's agent
            has no refiner (``refinement_at``).
        ValueError: ``days`` < 1, or a K < 0.
    """
    run_dir = Path(run_dir)
    if days < 1:
        raise ValueError(f"days must be >= 1, got {days}")
    if any(k < 0 for k in steps):
        raise ValueError(f"refinement steps must be >= 0, got {list(steps)}")
    scenario = load_scenario(run_dir / CONFIG_FILE)
    platform = scenario.focal if platform is None else platform
    root = scenario.seed if seed is None else seed
    held = {c.episodes: c for c in list_checkpoints(run_dir)}
    rows: list[dict[str, Any]] = []
    for episode in checkpoints:
        checkpoint = held.get(episode)
        if checkpoint is None:
            have = ", ".join(str(e) for e in sorted(held)) or "none"
            raise RefinerGainError(
                f"{run_dir}: no checkpoint after {episode} episodes (held: {have}); "
                "`training.keep_checkpoints` keeps them"
            )
        problem = intact(checkpoint)
        if problem is not None:
            raise RefinerGainError(f"{checkpoint.path}: damaged: {problem}")
        set_torch_threads(
            scenario, threads if threads is not None else checkpoint.state.get("threads")
        )
        env = make_env(scenario)
        lineup = {
            p: load_checked(
                checkpoint.path / p,
                scenario.platforms[p].agent,
                env,
                p,
                trusted=trust(scenario.platforms[p]),
            )
            for p in env.possible_agents
        }
        try:
            learner = lineup[platform]
            if not hasattr(learner, "refinement_at"):
                raise RefinerGainError(
                    f"{platform} plays {scenario.platforms[platform].agent}, which has no refiner "
                    "(pi_ddpg has)"
                )
            for day in range(days):
                scored: list[list[tuple[float, float]]] = []

                def score(_: Any, learner: Any = learner, scored: list = scored) -> None:
                    scored.append(learner.refinement_at(steps))

                play_day(
                    Lineup(env, lineup, scenario.focal),
                    [evaluation_seed(root, day)],
                    after_act=score,
                )
                for interval, per_k in enumerate(scored):
                    for k, (q_actor, q_refined) in zip(steps, per_k, strict=True):
                        rows.append(
                            {
                                "episode": episode,
                                "steps": k,
                                "day": day,
                                "interval": interval,
                                "q_actor": q_actor,
                                "q_refined": q_refined,
                                "gain": (q_refined - q_actor) / abs(q_actor) if q_actor else np.nan,
                            }
                        )
        finally:  # an out-of-process rival's process ends with its checkpoint's days
            close_agents(lineup.values())
    return pd.DataFrame(rows, columns=list(COLUMNS))
