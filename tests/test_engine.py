"""The one day loop (``marketsim.lab.engine.play_day``) and the one evaluation
(``marketsim.lab.evaluation.evaluate``): a greedy day neither explores nor learns, a group of
lineups in lockstep plays each lineup's own day, the evaluation's rows are the day's figures,
and a tournament's training writes no folder."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from marketsim.lab.daystats import DAY_COLUMNS
from marketsim.lab.engine import Group, Lineup, build_lineup, play_day, set_torch_threads
from marketsim.lab.evaluation import DAY_RESULT_COLUMNS, evaluate
from marketsim.lab.scenario import Scenario
from marketsim.lab.seeding import evaluation_seed

RULES = {"default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}}


def rule_scenario(seed: int = 2, horizon: int = 4) -> Scenario:
    platforms = {"platform_2": {"agent": "threshold"}, **RULES}
    return Scenario.from_dict(
        {"name": "engine", "seed": seed, "market": {"horizon": horizon}, "platforms": platforms}
    )


class Spy:
    """Wraps an agent and records how the loop calls it."""

    def __init__(self, agent) -> None:
        self.agent = agent
        self.explore: list[bool] = []
        self.observed = 0
        self.uses_reward_by_cell = False

    def begin_episode(self) -> None:
        self.agent.begin_episode()

    def act(self, obs, explore: bool = False):
        self.explore.append(explore)
        return self.agent.act(obs, explore=False)

    def observe(self, **transition) -> dict[str, float]:
        self.observed += 1
        assert set(transition) >= {"obs", "action", "reward", "next_obs"}
        return {"seen": float(self.observed)}


def test_a_greedy_day_does_not_explore_or_observe_and_a_learning_day_does() -> None:
    lineup = build_lineup(rule_scenario())
    spy = Spy(lineup.agents["platform_1"])
    lineup.agents["platform_1"] = spy
    lineup.learners = ("platform_1",)
    (greedy,) = play_day(lineup, [11])
    assert spy.explore == [False] * 4 and spy.observed == 0
    assert greedy.actions == {}  # a greedy day tracks no learner's actions

    spy.explore.clear()
    (learning,) = play_day(lineup, [11], learn=True)
    assert spy.explore == [True] * 4 and spy.observed == 4
    assert learning.mean_stats("platform_1") == {"seen": 2.5}
    assert learning.actions["platform_1"].shape == (4, lineup.env.grid.n_cells)
    # The spy played the same actions both times: the same day, the same figures.
    assert greedy.day_rows() == learning.day_rows()


def test_a_group_plays_each_lineups_own_day_in_lockstep() -> None:
    scenarios = [rule_scenario(seed) for seed in (1, 2, 3)]
    seeds = [101, 202, 303]
    alone = [
        play_day(build_lineup(s), [e])[0].day_rows() for s, e in zip(scenarios, seeds, strict=True)
    ]
    group = Group([build_lineup(s) for s in scenarios])
    together = [stats.day_rows() for stats in play_day(group, seeds)]
    assert together == alone
    assert alone[0] != alone[1]  # different days: the comparison can fail


def test_after_act_sees_the_actions_before_the_step() -> None:
    lineup = build_lineup(rule_scenario())
    seen: list[float] = []
    t_before: list[int] = []

    def look(actions) -> None:
        (mine,) = actions
        seen.append(float(np.mean(mine["platform_1"])))
        t_before.append(lineup.env.t)

    play_day(lineup, [5], after_act=look)
    assert seen == pytest.approx([0.3] * 4) and t_before == [0, 1, 2, 3]


def test_evaluate_rows_are_the_seats_day_figures() -> None:
    scenario = rule_scenario(horizon=3)
    background = build_lineup(scenario)
    seeds = [evaluation_seed(scenario.seed, d) for d in range(2)]
    focal = background.agents["platform_2"]
    rows = evaluate(focal, "platform_2", background, seeds)
    assert [tuple(r) for r in rows] == [DAY_RESULT_COLUMNS] * 2
    for day, (row, seed) in enumerate(zip(rows, seeds, strict=True)):
        (stats,) = play_day(Lineup(background.env, background.agents, "platform_1"), [seed])
        figures = stats.day_rows()
        assert row["day"] == day and row["env_seed"] == seed
        assert {c: row[c] for c in DAY_COLUMNS} == {c: figures[1][c] for c in DAY_COLUMNS}
        assert row["market_revenue"] == sum(f["revenue"] for f in figures)
        others = [f["revenue"] for k, f in enumerate(figures) if k != 1]
        assert row["background_revenue"] == sum(others) / len(others)


def test_a_tournament_match_trains_in_memory(monkeypatch, tmp_path: Path) -> None:
    from marketsim.lab.tournament import matches

    made: list[str] = []
    real = tempfile.mkdtemp
    monkeypatch.setattr(tempfile, "mkdtemp", lambda *a, **k: made.append("dir") or real(*a, **k))
    learner = {
        "agent": "ddpg",
        "learn": True,
        "params": {"batch_size": 4, "learning_starts": 4, "hidden_channels": 2},
    }
    scenario = Scenario.from_dict(
        {
            "name": "match",
            "seed": 3,
            "market": {"horizon": 3},
            "platforms": {"platform_1": learner, **RULES},
            "training": {"episodes": 2},
        }
    )
    set_torch_threads(scenario, 1)
    lineup = build_lineup(scenario)
    faults: list[dict] = []
    training = matches._train(scenario, lineup, "platform_1", None, faults)
    assert made == []  # no scratch folder
    assert [row["episode"] for row in training] == [0, 1]
    assert all(np.isfinite(row["always_accept_revenue"]) for row in training)
    assert lineup.agents["platform_1"].kind == "ddpg"
    assert faults == []  # in-process agents have none
