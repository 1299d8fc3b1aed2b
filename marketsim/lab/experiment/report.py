"""An experiment's tables and report: ``results.csv``, ``evaluation.csv``, ``report.md``.

``results.csv`` has one row per variant, seed and training day of the focal platform
(``RESULT_COLUMNS``, read from each seed's ``metrics.csv``); ``evaluation.csv`` one row per
variant and seed with a greedy evaluation (the trained policy and threshold against
always-accept on the same fresh days, ``reports.over_seeds.seed_row``). ``report.md`` puts the
figures (``experiment.figures``) beside a table per variant: the gain over always-accept at the
end of training and in the greedy evaluation, as means over seeds with their 95% t interval
(seeds as the unit). It is rewritten at every call, so an interrupted experiment reports what
finished.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from marketsim.files import read_table, write_text_atomic
from marketsim.lab.evaluation import read_evaluation
from marketsim.lab.experiment import figures
from marketsim.lab.experiment.config import Budget, Experiment
from marketsim.lab.experiment.tables import (
    EVALUATION_FILE,
    REFINER_GAIN_FILE,
    RESULTS_FILE,
    write_table,
)
from marketsim.lab.refiner_gains import COLUMNS as GAIN_COLUMNS
from marketsim.lab.reports.over_seeds import mean_interval, seed_row
from marketsim.lab.reports.run_figures import grid_of_traces
from marketsim.lab.rundir import (
    REFERENCE_COLUMN,
    platform_metrics,
    read_actions,
    read_metrics,
    read_traces,
    seed_dir,
)

REPORT_FILE = "report.md"
METRICS = (
    "revenue",
    REFERENCE_COLUMN,
    "revenue_standard",
    "revenue_discount",
    "matched_1",
    "matched_2",
    "matched_3",
    "match_rate",
    "q_actor",
    "q_refined",
)
RESULT_COLUMNS = ("variant", "seed", "episode", *METRICS[:2], "gain_pct", *METRICS[2:])
EVALUATION_COLUMNS = (
    "variant",
    "seed",
    "days",
    "always_accept",
    "trained_pct",
    "trained_low_pct",
    "trained_high_pct",
    "trained_wins",
    "threshold_pct",
)
FINAL_SHARE = 10  # "the end of training": its last tenth


def gather_results(experiment: Experiment, budget: Budget, out: Path) -> pd.DataFrame:
    """The focal platform's training days of every variant and seed found in ``out``."""
    frames = []
    for v in experiment.variants:
        for seed in budget.seeds:
            metrics = read_metrics(seed_dir(out / "runs" / v, seed))
            if metrics.empty:
                continue
            mine = platform_metrics(metrics, experiment.focal(v)).reindex(
                columns=["episode", *METRICS]
            )
            mine.insert(0, "seed", seed)
            mine.insert(0, "variant", v)
            frames.append(mine)
    if not frames:
        return pd.DataFrame(columns=list(RESULT_COLUMNS))
    results = pd.concat(frames, ignore_index=True)
    results["gain_pct"] = 100 * (results["revenue"] / results[REFERENCE_COLUMN] - 1)
    return results[list(RESULT_COLUMNS)]


def gather_evaluation(experiment: Experiment, budget: Budget, out: Path) -> pd.DataFrame:
    """Each seed's greedy evaluation (trained and threshold against always-accept), for the
    variants and seeds evaluated so far."""
    rows = []
    for v in experiment.variants:
        for seed in budget.seeds:
            run = seed_dir(out / "runs" / v, seed)
            if read_evaluation(run).empty:
                continue
            row = seed_row(run, seed)
            trained = row["trained"]
            rows.append(
                {
                    "variant": v,
                    "seed": seed,
                    "days": row["days"],
                    "always_accept": row["always_accept"],
                    "trained_pct": trained["pct"],
                    "trained_low_pct": trained["low_pct"],
                    "trained_high_pct": trained["high_pct"],
                    "trained_wins": trained["wins"],
                    "threshold_pct": row["threshold"]["pct"],
                }
            )
    return pd.DataFrame(rows, columns=list(EVALUATION_COLUMNS))


def read_results(out: str | Path) -> pd.DataFrame:
    """An experiment folder's ``results.csv`` (``RESULT_COLUMNS``; ``files.read_table``)."""
    return read_table(Path(out) / RESULTS_FILE, RESULT_COLUMNS)


def write_report(experiment: Experiment, budget: Budget, out: Path) -> Path:
    """Write ``results.csv``, ``evaluation.csv``, the figures and ``report.md``; returns the
    report's path."""
    results = gather_results(experiment, budget, out)
    evaluation = gather_evaluation(experiment, budget, out)
    write_table(out / RESULTS_FILE, results, RESULT_COLUMNS)
    write_table(out / EVALUATION_FILE, evaluation, EVALUATION_COLUMNS)
    lines = _head(experiment, budget, out, results)
    if results.empty:
        lines += ["", "No training day has finished yet."]
    else:
        lines += _training_section(experiment, results)
        lines += _evaluation_section(experiment, evaluation)
        lines += _figures(experiment, budget, out, results)
    path = out / REPORT_FILE
    write_text_atomic(path, "\n".join(lines).rstrip() + "\n")
    return path


# --------------------------------------------------------------------------- text


def _head(experiment: Experiment, budget: Budget, out: Path, results: pd.DataFrame) -> list[str]:
    seeds = ", ".join(str(s) for s in budget.seeds)
    evaluation = (
        "the scenario's evaluation days"
        if budget.evaluation is None
        else f"{budget.evaluation} greedy evaluation day(s)"
    )
    lines = [
        f"# Experiment `{experiment.name}`: the {budget.name} budget",
        "",
        f"- Base scenario: `{experiment.base.name}`. Every variant trains {budget.episodes} "
        f"episode(s) on each of the seeds {seeds}, then plays {evaluation}.",
        f"- Rerun or continue: `marketsim experiment {experiment.source} --budget {budget.name} "
        f"--out {out}`.",
        "",
        "| variant | focal | changes | seeds with days | days per seed |",
        "|---|---|---|---:|---:|",
    ]
    for v in experiment.variants:
        mine = results[results["variant"] == v]
        days = mine.groupby("seed")["episode"].count()
        done = (
            f"{days.min()}-{days.max()}"
            if len(days) and days.min() != days.max()
            else (str(days.max()) if len(days) else "0")
        )
        changes = ", ".join(
            f"`{k}: {json.dumps(val)}`" for k, val in experiment.settings[v].items()
        )
        lines.append(
            f"| **{v}** | {experiment.focal(v)} | {changes or 'none'} | {len(days)} | {done} |"
        )
    return lines


def _training_section(experiment: Experiment, results: pd.DataFrame) -> list[str]:
    lines = [
        "",
        "## Training: the focal platform against always-accept on the same days",
        "",
        f"Gain over always-accept in percent, per seed the mean over the last "
        f"{100 // FINAL_SHARE}% of its training days (exploration noise included), then the "
        "mean over seeds with its 95% t interval (seeds as the unit).",
        "",
        "| variant | gain, end of training | 95% CI | seeds above | gain, first tenth |",
        "|---|---:|---|---:|---:|",
    ]
    for v in experiment.variants:
        mine = results[(results["variant"] == v) & results["gain_pct"].notna()]
        if mine.empty:
            lines.append(f"| {v} | - (no learner: no always-accept day to compare with) | | | |")
            continue
        last, first = [], []
        for _, seed_days in mine.groupby("seed"):
            gains = seed_days.sort_values("episode")["gain_pct"].to_numpy(dtype=float)
            tenth = max(1, len(gains) // FINAL_SHARE)
            last.append(float(np.mean(gains[-tenth:])))
            first.append(float(np.mean(gains[:tenth])))
        mean, low, high = mean_interval(last)
        lines.append(
            f"| {v} | {mean:+.2f}% | {_interval(low, high)} | {sum(g > 0 for g in last)}/"
            f"{len(last)} | {float(np.mean(first)):+.2f}% |"
        )
    return lines


def _evaluation_section(experiment: Experiment, evaluation: pd.DataFrame) -> list[str]:
    if evaluation.empty:
        return []
    lines = [
        "",
        "## Greedy evaluation after training",
        "",
        "Each seed's trained policy, without exploration noise, against always-accept in the "
        "same seat on the same fresh days (and the threshold rule on them): per seed the mean "
        "paired daily gain, then the mean over seeds with its 95% t interval.",
        "",
        "| variant | seeds | trained vs always-accept | 95% CI | seeds above | threshold |",
        "|---|---:|---:|---|---:|---:|",
    ]
    for v in experiment.variants:
        mine = evaluation[evaluation["variant"] == v]
        if mine.empty:
            continue
        mean, low, high = mean_interval(list(mine["trained_pct"].astype(float)))
        above = int((mine["trained_pct"] > 0).sum())
        threshold = float(mine["threshold_pct"].astype(float).mean())
        lines.append(
            f"| {v} | {len(mine)} | {mean:+.2f}% | {_interval(low, high)} | {above}/{len(mine)} "
            f"| {threshold:+.2f}% |"
        )
    return lines


def _interval(low: float, high: float) -> str:
    if math.isnan(low) or math.isnan(high):
        return "- (one seed)"
    return f"[{low:+.2f}%, {high:+.2f}%]"


def _figures(experiment: Experiment, budget: Budget, out: Path, results: pd.DataFrame) -> list[str]:
    variants = [v for v in experiment.variants if (results["variant"] == v).any()]
    lines = ["", "## Figures", ""]
    data: dict[str, object] = {"results": results, "variants": variants}
    figures.write(
        "curves",
        out,
        data,
        column="revenue",
        ylabel="daily revenue (fare units)",
        title="Focal platform's revenue per training day",
    )
    lines += [
        "![Revenue per training day](curves.png)",
        "",
        "Mean over seeds, with the 25-75% band of the seeds; dashed: always-accept in the same "
        "seat on the same days.",
        "",
    ]
    if results["gain_pct"].notna().any():
        figures.write("gain", out, data)
        lines += ["![Gain over always-accept](gain.png)", "", "The same as a gain in percent.", ""]
    pairs = [p for p in experiment.compare if p[0] in variants and p[1] in variants]
    if pairs:
        figures.write("improvement", out, data | {"pairs": pairs})
        lines += [
            "![Per-episode improvement](improvement.png)",
            "",
            "Per training day, a's revenue over b's on the same seed and day, in percent: the "
            "mean over seeds with the 25-75% band.",
            "",
        ]
    figures.write("operations", out, data)
    lines += [
        "![Operational metrics](operations.png)",
        "",
        "Standard and Discount revenue, matched orders by type and the idle-driver match rate "
        "per training day (means over seeds).",
        "",
    ]
    if figures.write("q_gain", out, data):
        lines += [
            "![Refiner's Q gain](q_gain.png)",
            "",
            "The refiner's gain in the critic's value, `q_refined - q_actor`, per training day "
            "(pi-DDPG only).",
            "",
        ]
    lines += _refiner_gain_section(experiment, budget, out)
    policy = _policies(experiment, budget, out, variants)
    if policy is not None:
        actions, grid, minutes = policy
        figures.write("policy", out, {"actions": actions, "grid": grid, "minutes": minutes})
        lines += [
            "![Policy evolution](policy.png)",
            "",
            "The focal platform's discount ratio per interval (x, hour) and cell (y, by ring, "
            "the centre at the bottom), mean over seeds: episode 1, then blocks of episodes.",
            "",
        ]
    return lines


def read_refiner_gain(out: str | Path) -> pd.DataFrame | None:
    """An experiment folder's ``refiner_gain.csv``, or None if it has none."""
    path = Path(out) / REFINER_GAIN_FILE
    return read_table(path, GAIN_COLUMNS) if path.is_file() else None


def _refiner_gain_section(experiment: Experiment, budget: Budget, out: Path) -> list[str]:
    gain = experiment.refiner_gain
    gains = read_refiner_gain(out) if gain is not None else None
    if gain is None or gains is None or gains.empty:
        return []
    figures.write("refiner_steps", out, {"gains": gains})
    seed = gain.seed_of(budget)
    lines = [
        "![Refiner's gain by K](refiner_steps.png)",
        "",
        "The refiner's Q gain per decision, `(q_refined - q_actor) / |q_actor|` (the paper's "
        f"`q_refined / q_actor - 1` where Q > 0), of `{gain.variant}`'s "
        f"seed {seed} at its kept checkpoints: each checkpoint plays {gain.days} fresh day(s) "
        "greedily, and every K is scored on the same states, actor's actions and critic "
        f"(`{REFINER_GAIN_FILE}`).",
        "",
        "| checkpoint (episodes) | K | decisions | median gain | mean gain | gain > 0 |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for (episode, k), rows in gains.groupby(["episode", "steps"], sort=True):
        pct = 100.0 * pd.to_numeric(rows["gain"], errors="coerce").dropna()
        lines.append(
            f"| {episode} | {k} | {len(pct)} | {pct.median():+.3f}% | {pct.mean():+.3f}% | "
            f"{100.0 * (pct > 0).mean():.0f}% |"
        )
    return lines + [""]


def _policies(
    experiment: Experiment, budget: Budget, out: Path, variants: list[str]
) -> tuple[dict[str, np.ndarray], Any, float] | None:
    """Per learning variant, the focal platform's actions (episodes, T, N) averaged over the
    seeds (over the episodes every seed has), in the grid's cell order."""
    actions: dict[str, np.ndarray] = {}
    grid = minutes = None
    for v in variants:
        runs = [seed_dir(out / "runs" / v, s) for s in budget.seeds]
        held = [read_actions(run, experiment.focal(v)) for run in runs]
        held = [a for a in held if a is not None and len(a)]
        traces = next((t for t in map(read_traces, runs) if t is not None), None)
        if not held or traces is None:
            continue
        grid, reorder = grid_of_traces(traces)
        minutes = float(traces["interval_minutes"])
        n = min(len(a) for a in held)
        actions[v] = np.mean([a[:n].astype(np.float64) for a in held], axis=0)[..., reorder]
    return (actions, grid, minutes) if actions else None
