"""Greedy evaluation: evaluation.csv's documented columns, common random numbers across
policies, the report's comparison, and the paired-difference statistics on known answers."""

from __future__ import annotations

import csv
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import agents
from marketsim.lab.evaluation import (
    BASELINE,
    COMPARATORS,
    EVALUATION_COLUMNS,
    read_evaluation,
    summarize,
)
from marketsim.lab.rundir import read_metrics
from marketsim.lab.runs import run_scenario
from marketsim.lab.scenario import Scenario, load_scenario, make_env
from marketsim.lab.seeding import evaluation_seed
from marketsim.lab.stats import paired_difference, t_cdf, t_quantile

ROOT = Path(__file__).parents[1]
DAYS = 3
POLICIES = ["trained", *(label for label, _, _ in COMPARATORS)]


def learning_scenario(**platform_1: object) -> Scenario:
    learner = {
        "agent": "pi_ddpg",
        "learn": True,
        "params": {
            "batch_size": 8,
            "learning_starts": 8,
            "hidden_channels": 4,
            "buffer_size": 500,
            "refine_steps_max": 2,
        },
    }
    learner.update(platform_1)
    return Scenario.from_dict(
        {
            "name": "eval_test",
            "seed": 5,
            "market": {"horizon": 6},
            "platforms": {
                "platform_1": learner,
                "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
            },
            "training": {"episodes": 2, "checkpoint_every": 0},
            "evaluation": {"episodes": DAYS},
        }
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "run"
    return run_scenario(learning_scenario(), out_dir=out, progress=False, threads=1)


def evaluation_rows(run: Path) -> list[dict[str, str]]:
    with open(run / "evaluation.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_evaluation_csv_has_the_documented_columns_one_row_per_day_seat_policy(
    run_dir: Path,
) -> None:
    with open(run_dir / "evaluation.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert tuple(reader.fieldnames or ()) == EVALUATION_COLUMNS
    doc = (ROOT / "docs" / "outputs.md").read_text()
    section = doc[doc.index("## evaluation.csv") :]
    missing = [c for c in EVALUATION_COLUMNS if f"`{c}`" not in section]
    assert not missing, missing

    assert [(int(r["day"]), r["policy"]) for r in rows] == [
        (d, p) for d in range(DAYS) for p in POLICIES
    ]
    assert {r["seat"] for r in rows} == {"platform_1"}
    assert {r["checkpoint_episodes"] for r in rows} == {"2"}
    trained = [r for r in rows if r["policy"] == "trained"]
    assert {r["agent"] for r in trained} == {"pi_ddpg"}
    for row in rows:
        matched = sum(int(row[f"matched_{j}"]) for j in (1, 2, 3))
        assert float(row["match_rate"]) == pytest.approx(matched / int(row["idle_drivers"]))
        assert float(row["revenue"]) <= float(row["market_revenue"]) + 1e-9


def test_every_policy_faces_the_same_days_which_are_not_training_days(run_dir: Path) -> None:
    rows = evaluation_rows(run_dir)
    training_seeds = set(read_metrics(run_dir)["env_seed"])
    for day in range(DAYS):
        today = [r for r in rows if int(r["day"]) == day]
        assert {int(r["env_seed"]) for r in today} == {evaluation_seed(5, day)}
        # Common random numbers: the market's orders are the same whatever the seat plays.
        orders = {tuple(r[f"orders_{j}"] for j in (1, 2, 3)) for r in today}
        assert len(orders) == 1, orders
        # ...while the policies do differ (the comparison is not vacuous).
        assert len({r["revenue"] for r in today}) > 1
        assert int(today[0]["env_seed"]) not in training_seeds


def test_evaluation_is_greedy_and_repeatable(run_dir: Path, tmp_path: Path) -> None:
    # Greedy: the trained rows are what the checkpointed agents give with act(explore=False),
    # played here by hand; with the exploration noise (restored from the checkpoint, so
    # repeatable too) the seat earns otherwise on every day.
    rows = [r for r in evaluation_rows(run_dir) if r["policy"] == "trained"]
    checkpoint = run_dir / "checkpoints" / "ep-000002"
    env = make_env(load_scenario(run_dir / "config.yaml"))
    for explore in (False, True):
        lineup = {p: agents.load(checkpoint / p) for p in env.possible_agents}
        for day, row in enumerate(rows):
            obs, _ = env.reset(seed=evaluation_seed(5, day))
            for agent in lineup.values():
                agent.begin_episode()
            revenue = 0.0
            while env.agents:
                actions = {
                    p: lineup[p].act(obs[p], explore=p == "platform_1" and explore)
                    for p in env.agents
                }
                obs, rewards, _, _, _ = env.step(actions)
                revenue += rewards["platform_1"]
            if explore:
                assert float(row["revenue"]) != pytest.approx(revenue, rel=1e-9), day
            else:
                assert float(row["revenue"]) == pytest.approx(revenue, rel=1e-9), day

    before = (run_dir / "evaluation.csv").read_bytes()
    result = subprocess.run(
        [sys.executable, "-m", "marketsim", "evaluate", run_dir, "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "evaluation: " in result.stdout and "report: " in result.stdout
    assert (run_dir / "evaluation.csv").read_bytes() == before  # no noise, same checkpoint

    other = subprocess.run(
        [sys.executable, "-m", "marketsim", "evaluate", run_dir, "--episodes", "2", "--seed", "9"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert other.returncode == 0, other.stderr
    rows = evaluation_rows(run_dir)
    assert {int(r["env_seed"]) for r in rows} == {evaluation_seed(9, d) for d in range(2)}
    (run_dir / "evaluation.csv").write_bytes(before)  # leave the fixture as it was

    not_a_run = subprocess.run(
        [sys.executable, "-m", "marketsim", "evaluate", tmp_path],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert not_a_run.returncode == 2 and "not a run folder" in not_a_run.stderr
    assert "Traceback" not in not_a_run.stderr


def test_report_opens_with_the_comparison_to_always_accept(run_dir: Path) -> None:
    from marketsim.lab.reports.run import write_report

    report = write_report(run_dir).read_text()
    first_screen = report[: report.index("## Result")]
    assert "## Greedy evaluation" in first_screen
    summaries = {s.policy: s for s in summarize(read_evaluation(run_dir))}
    trained, base = summaries["trained"], summaries[BASELINE]
    vs = trained.vs_baseline
    assert vs is not None
    assert vs.mean == pytest.approx(trained.mean_revenue - base.mean_revenue)
    sentence = next(line for line in first_screen.splitlines() if "greedy evaluation" in line)
    assert f"{trained.mean_revenue:.3g}" in sentence or f"{trained.mean_revenue:,.1f}" in sentence
    assert f"on {DAYS} fresh days" in sentence and f"of {DAYS} days" in sentence
    table = [line for line in first_screen.splitlines() if line.startswith("| platform_1")]
    assert [re.split(r"\s*\|\s*", line)[2].strip("*") for line in table] == POLICIES
    for name in ("learning_curve.png", "refiner_gain.png", "policy_evolution.png"):
        assert f"({name})" in report and (run_dir / name).is_file(), name


def test_paired_difference_on_a_known_answer() -> None:
    a = np.array([12.0, 13.0, 14.0, 15.0, 16.0])
    b = np.array([11.0, 10.0, 9.0, 10.0, 10.0])
    d = paired_difference(a, b)
    # By hand: differences 1, 3, 5, 5, 6; mean 4; sd sqrt((9 + 1 + 1 + 1 + 4) / 4) = 2;
    # t(0.975, 4) = 2.7764451; half-width 2.7764451 * 2 / sqrt(5) = 2.4833280.
    assert d.n == 5 and d.mean == pytest.approx(4.0) and d.std == pytest.approx(2.0)
    assert (d.low, d.high) == pytest.approx((1.5166720, 6.4833280), abs=1e-6)
    assert d.wins == 5 and d.ties == 0
    tie = paired_difference([1.0, 2.0, 3.0], [1.0, 3.0, 2.0])
    assert (tie.wins, tie.ties, tie.mean) == (1, 1, 0.0)
    # Pairing removes what both share: the day's level of demand.
    days = np.array([100.0, 200.0, 300.0, 400.0, 500.0])
    paired = paired_difference(days + [2.0, 3.0, 1.0, 2.0, 2.0], days)
    mismatched = paired_difference(days + [2.0, 3.0, 1.0, 2.0, 2.0], np.roll(days, 1))
    assert paired.low > 0 and paired.high - paired.low < 3.0
    assert mismatched.high - mismatched.low > 100 * (paired.high - paired.low)
    one = paired_difference([2.0], [1.0])
    assert one.mean == 1.0 and math.isnan(one.low) and one.wins == 1
    with pytest.raises(ValueError, match="equally long"):
        paired_difference([1.0, 2.0], [1.0])


@pytest.mark.parametrize(
    ("p", "df", "expected"),
    [  # Student t quantiles from standard tables
        (0.975, 1, 12.706204736),
        (0.975, 2, 4.302652730),
        (0.975, 4, 2.776445105),
        (0.975, 9, 2.262157163),
        (0.975, 19, 2.093024054),
        (0.95, 10, 1.812461123),
        (0.975, 999, 1.962341461),
        (0.025, 4, -2.776445105),
    ],
)
def test_t_quantile_matches_tables(p: float, df: int, expected: float) -> None:
    assert t_quantile(p, df) == pytest.approx(expected, abs=1e-7)
    assert t_cdf(expected, df) == pytest.approx(p, abs=1e-9)
