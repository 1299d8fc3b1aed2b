"""Greedy evaluation of a run's policies against rule-based policies in the same seat.

``evaluate_run(run_dir)`` restores every platform's agent from the run's newest checkpoint and,
for each evaluated seat (every learning platform; the focal platform if none learns), plays
the seat's own policy and three rules in its place, on the same fresh days:

- ``trained`` (or ``scenario`` for a platform that did not learn): the checkpointed agent,
  greedy: ``act(obs, explore=False)``, no ``observe``, no ``end_episode`` (so a pi-DDPG keeps
  the refinement steps training left it with);
- ``always_accept``: ratio 1 everywhere (the baseline the others are compared with);
- ``fixed_ratio_0.3``: ratio 0.3 everywhere (the rivals' policy in the paper);
- ``threshold``: the state-dependent rule of ``agents.rules.Threshold`` at its defaults.

The other platforms play their checkpointed agents greedily (rules as configured, other
learners as trained). Day d is reset with ``evaluation_seed(seed, d)`` (spawn key 2: never a
training day), the same for every policy and seat, so the market's orders are identical across
policies and a policy's daily revenue minus always_accept's on the same day is a paired
difference (common random numbers; ``marketsim.lab.stats``).

``evaluation.csv`` has one row per day, seat and policy; the columns are documented in
``docs/outputs.md`` (``EVALUATION_COLUMNS``, and ``faults``, the seat's faults of the day, when
an agent runs out of process). The faults of every platform go to ``faults.csv`` (phase
``eval``, the day, seat and policy: ``marketsim.lab.faults``), the out-of-process agents' stderr
to ``logs/<platform>.evaluation.stderr.log``; every agent is closed when the evaluation ends.

Both this and a tournament's evaluation days (``marketsim.lab.tournament.matches``) are
``evaluate(focal, seat, background, env_seeds)``: the one way to play a focal policy in a seat
against a background (Melting Pot's evaluator), greedy days of ``engine.play_day``, one row
per day (``DAY_RESULT_COLUMNS``).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

import agents
from marketsim.files import csv_cells, folder_lock, read_table, write_text_atomic
from marketsim.lab.checkpoints import CHECKPOINTS_DIR, intact, newest_checkpoint
from marketsim.lab.daystats import DAY_COLUMNS
from marketsim.lab.engine import ActHook, Lineup, play_day, set_torch_threads
from marketsim.lab.faults import (
    EVAL,
    FAULTS_COLUMN,
    FAULTS_FILE,
    LOGS_DIR,
    FaultLog,
    any_out_of_process,
    bind_agents,
    close_agents,
    take_faults,
)
from marketsim.lab.lineup import agent_layout, load_checked, trust
from marketsim.lab.rundir import CONFIG_FILE, EVALUATION_FILE
from marketsim.lab.scenario import load_scenario, make_env
from marketsim.lab.seeding import evaluation_seed
from marketsim.lab.stats import PairedDifference, paired_difference

if TYPE_CHECKING:
    import pandas as pd

BASELINE = "always_accept"
# (policy label, agent kind, parameters) of the rules every seat is compared with.
COMPARATORS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    (BASELINE, "always_accept", {}),
    ("fixed_ratio_0.3", "fixed_ratio", {"ratio": 0.3}),
    ("threshold", "threshold", {}),
)
OWN_POLICY = {True: "trained", False: "scenario"}  # label of the seat's own agent, by `learn`
EVALUATION_COLUMNS = (
    "seat",
    "policy",
    "agent",
    "day",
    "env_seed",
    "checkpoint_episodes",
    *DAY_COLUMNS,
    "market_revenue",
)


# One row of ``evaluate`` per day: the day, its env seed, the seat's figures of the day
# (``DAY_COLUMNS``: revenue, matches, match rate, share, and the market's orders, service rate
# and Gini, which every platform's figures hold alike), the market's revenue (all platforms,
# fare units) and the background's (the mean over the other seats).
DAY_RESULT_COLUMNS = ("day", "env_seed", *DAY_COLUMNS, "market_revenue", "background_revenue")


class EvaluationError(ValueError):
    """A run folder cannot be evaluated (not a run, or no checkpoint)."""


def evaluate(
    focal: Any,
    seat: str,
    background: Lineup,
    env_seeds: Sequence[int],
    *,
    after_act: ActHook | None = None,
    on_day: Callable[[], Any] | None = None,
    faults: list[dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Play ``focal`` in ``seat`` against ``background`` on greedy days.

    Args:
        focal: the agent evaluated.
        seat: the platform whose seat it takes.
        background: the env and the agents of the other seats (the seat's own is not played).
        env_seeds: one day per seed (``evaluation_seed(seed, d)`` for day d: never a training
            day, and the same for every policy: paired differences).
        after_act: ``engine.play_day``'s hook, at each interval before the step.
        on_day: called after each day (a progress bar).
        faults: if given, every platform's faults of each day are appended to it
            (``faults.take_faults`` rows with ``phase`` ``eval`` and the ``day``).

    Returns:
        One row per day, in order, with the columns ``DAY_RESULT_COLUMNS``.
    """
    platforms = list(background.env.possible_agents)
    k = platforms.index(seat)
    lineup = Lineup(background.env, {**background.agents, seat: focal}, background.focal)
    rows = []
    for day, env_seed in enumerate(env_seeds):
        (stats,) = play_day(lineup, [env_seed], after_act=after_act)
        if faults is not None:
            faults += take_faults(lineup.agents, phase=EVAL, day=day)
        day_rows = stats.day_rows()
        others = [r for j, r in enumerate(day_rows) if j != k]
        rows.append(
            {
                "day": day,
                "env_seed": env_seed,
                **{c: day_rows[k][c] for c in DAY_COLUMNS},
                "market_revenue": float(sum(r["revenue"] for r in day_rows)),
                "background_revenue": float(
                    sum(r["revenue"] for r in others) / max(len(others), 1)
                ),
            }
        )
        if on_day is not None:
            on_day()
    return rows


def evaluate_run(
    run_dir: str | Path,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    progress: bool = True,
    threads: int | None = None,
) -> Path:
    """Evaluate a run's newest checkpoint greedily and write ``run_dir/evaluation.csv``.

    Args:
        run_dir: the run folder.
        episodes: evaluation days (default: the scenario's ``evaluation.episodes``), >= 1.
        seed: root seed of the evaluation days (default: the scenario's seed).
        progress: show a progress bar.
        threads: torch threads (default: the checkpoint's).

    Returns:
        The path of ``evaluation.csv`` (written atomically, once every day is played).

    Raises:
        EvaluationError: ``run_dir`` is not a run folder or has no checkpoint.
        ValueError: ``episodes`` or ``seed`` out of range.
        FolderInUse: another process is writing the run.
    """
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_FILE).is_file():
        raise EvaluationError(f"{run_dir} is not a run folder (no {CONFIG_FILE})")
    with folder_lock(run_dir):  # not while another process writes the run
        return _evaluate_locked(run_dir, episodes, seed, progress, threads)


def _evaluate_locked(
    run_dir: Path, episodes: int | None, seed: int | None, progress: bool, threads: int | None
) -> Path:
    scenario = load_scenario(run_dir / CONFIG_FILE)
    checkpoint = newest_checkpoint(run_dir)
    if checkpoint is None:
        raise EvaluationError(f"no checkpoint in {run_dir / CHECKPOINTS_DIR} to evaluate")
    problem = intact(checkpoint)
    if problem is not None:
        raise EvaluationError(f"the newest checkpoint is damaged: {problem}")
    changes = {"evaluation.episodes": episodes, "seed": seed}
    scenario = scenario.with_({key: value for key, value in changes.items() if value is not None})
    days, root = scenario.evaluation.episodes, scenario.seed
    if days < 1:  # a scenario may skip its evaluation (0); this verb needs a day
        raise EvaluationError(
            f"evaluation.episodes is 0 in {run_dir / CONFIG_FILE}; give --episodes N (>= 1)"
        )
    set_torch_threads(scenario, threads if threads is not None else checkpoint.state.get("threads"))

    env = make_env(scenario)
    lineup: dict[str, Any] = {}
    policies: dict[str, list[tuple[str, Any]]] = {}
    try:
        for p in env.possible_agents:
            spec = scenario.platforms[p]
            lineup[p] = load_checked(checkpoint.path / p, spec.agent, env, p, trusted=trust(spec))
        seats = scenario.learners or (scenario.focal,)
        for seat in seats:
            own = (OWN_POLICY[scenario.platforms[seat].learn], lineup[seat])
            rules = [
                (
                    label,
                    agents.make(
                        kind,
                        env.observation_space(seat),
                        env.action_space(seat),
                        layout=agent_layout(env),
                        **params,
                    ),
                )
                for label, kind, params in COMPARATORS
            ]
            policies[seat] = [own, *rules]
        bind_agents(lineup, run_dir / LOGS_DIR, role=".evaluation")
        env_seeds = [evaluation_seed(root, day) for day in range(days)]
        played, faults = _play(Lineup(env, lineup, scenario.focal), policies, env_seeds, progress)
    finally:  # out-of-process agents' processes end with the evaluation, however it ends
        close_agents([*lineup.values(), *(a for mine in policies.values() for _, a in mine)])

    columns = EVALUATION_COLUMNS
    if any_out_of_process(lineup):
        columns += (FAULTS_COLUMN,)
    rows = [
        {
            "seat": seat,
            "policy": label,
            "agent": agent.kind,
            "day": day,
            "env_seed": env_seeds[day],
            "checkpoint_episodes": checkpoint.episodes,
            **{k: played[seat, label][day][k] for k in (*DAY_COLUMNS, "market_revenue")},
            FAULTS_COLUMN: sum(
                1
                for f in faults
                if (f["seat"], f["policy"], f["day"], f["platform"]) == (seat, label, day, seat)
            ),
        }
        for day in range(days)
        for seat in seats
        for label, agent in policies[seat]
    ]

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(csv_cells(r) for r in rows)
    path = run_dir / EVALUATION_FILE
    write_text_atomic(path, buffer.getvalue())
    FaultLog(run_dir / FAULTS_FILE).replace_evaluation(faults)
    return path


def _play(
    background: Lineup,
    policies: dict[str, list[tuple[str, Any]]],
    env_seeds: list[int],
    progress: bool,
) -> tuple[dict[tuple[str, str], list[dict[str, Any]]], list[dict[str, Any]]]:
    """Every (seat, policy) of ``policies`` on the days of ``env_seeds`` against
    ``background``: its ``evaluate`` rows, and the faults of every platform (``faults.csv``
    rows: phase ``eval``, the day, the seat and the policy)."""
    played: dict[tuple[str, str], list[dict[str, Any]]] = {}
    faults: list[dict[str, Any]] = []
    total = len(env_seeds) * sum(len(v) for v in policies.values())
    with tqdm(total=total, desc="evaluation", unit="day", disable=not progress) as bar:
        for seat, mine in policies.items():
            for label, agent in mine:
                found: list[dict[str, Any]] = []
                played[seat, label] = evaluate(
                    agent, seat, background, env_seeds, on_day=bar.update, faults=found
                )
                faults += [{**row, "seat": seat, "policy": label} for row in found]
    return played, faults


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class PolicySummary:
    """One policy in one seat over the evaluation days.

    Attributes:
        seat: the platform whose seat the policy took.
        policy: the policy label (``trained``, ``always_accept``, ...).
        agent: its agent kind.
        days: evaluation days.
        mean_revenue: mean daily revenue of the seat (fare units).
        std_revenue: its standard deviation over days (NaN for one day).
        match_rate: mean day match rate of the seat.
        service_rate: mean market service rate.
        vs_baseline: the paired difference of daily revenue to always_accept on the same
            days (None for always_accept itself).
    """

    seat: str
    policy: str
    agent: str
    days: int
    mean_revenue: float
    std_revenue: float
    match_rate: float
    service_rate: float
    vs_baseline: PairedDifference | None


def read_evaluation(run_dir: str | Path) -> pd.DataFrame:
    """A run's ``evaluation.csv`` (``files.read_table``): one row per evaluation day, seat
    and policy, the columns ``EVALUATION_COLUMNS`` (``docs/outputs.md``); an empty frame if
    the run was not evaluated."""
    return read_table(Path(run_dir) / EVALUATION_FILE, EVALUATION_COLUMNS)


def summarize(evaluation: pd.DataFrame) -> list[PolicySummary]:
    """Per seat and policy (in the order they appear) of ``read_evaluation``, the mean
    revenue and the paired difference to always_accept on the same days.

    Raises:
        ValueError: a policy's days are not the baseline's (they would not pair).
    """
    groups = {
        key: mine.sort_values("day", kind="stable")
        for key, mine in evaluation.groupby(["seat", "policy"], sort=False)
    }
    out = []
    for (seat, policy), mine in groups.items():
        revenue = mine["revenue"].to_numpy(dtype=float)
        baseline = groups.get((seat, BASELINE))
        vs = None
        if policy != BASELINE and baseline is not None:
            if list(baseline["env_seed"]) != list(mine["env_seed"]):
                raise ValueError(f"{seat}: {policy} and {BASELINE} played on different days")
            vs = paired_difference(revenue, baseline["revenue"].to_numpy(dtype=float))
        n = len(revenue)
        mean = sum(revenue) / n
        std = math.sqrt(sum((v - mean) ** 2 for v in revenue) / (n - 1)) if n > 1 else math.nan
        out.append(
            PolicySummary(
                seat=seat,
                policy=policy,
                agent=str(mine["agent"].iloc[0]),
                days=n,
                mean_revenue=float(mean),
                std_revenue=float(std),
                match_rate=_mean(mine["match_rate"]),
                service_rate=_mean(mine["service_rate"]),
                vs_baseline=vs,
            )
        )
    return out


def _mean(values: pd.Series) -> float:
    numbers = values.dropna().to_numpy(dtype=float)
    return float(sum(numbers) / len(numbers)) if len(numbers) else math.nan
