"""``report.md`` of a run folder: a headline table and the figures that explain it.

``write_report(run_dir)`` reads ``config.yaml``, ``metrics.csv`` and ``traces.npz`` (written by
``marketsim.lab.runner``), and for a run with learners ``evaluation.csv`` and ``actions/*.npy``, and
writes ``report.md`` with PNG figures beside it. It can be re-run at any time, also on a run
that was interrupted (it reports the episodes that finished).

For learners the first screen says how the trained policy compares with always_accept in the
greedy evaluation (mean daily revenue, paired difference with its 95% t interval, days won);
further down come the learning curves against the always-accept level on the same seeds, the
refiner's Q gain (pi-DDPG) and the policy's evolution over blocks of episodes.

The text of one document, section by section, with the words that explain each figure; the
evaluation's first screen is ``marketsim.lab.reports.run_evaluation``'s, the figures are
drawn in ``marketsim.lab.reports.run_figures``.
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

import agents
from marketsim.core.profiles import interval_text
from marketsim.files import write_text_atomic
from marketsim.lab.evaluation import read_evaluation
from marketsim.lab.faults import FAULTS_FILE, LOGS_DIR, read_faults
from marketsim.lab.reports import formatting as fmt
from marketsim.lab.reports import run_figures as figures
from marketsim.lab.reports.faults import faults_section
from marketsim.lab.reports.learners import multi_learner_section
from marketsim.lab.reports.run_evaluation import REVENUE_UNIT, evaluation_section
from marketsim.lab.rundir import (
    ACTIONS_DIR,
    CONFIG_FILE,
    EVALUATION_FILE,
    METRICS_FILE,
    REFERENCE_COLUMN,
    REPORT_FILE,
    RUNNER_COLUMNS,
    TRACES_FILE,
    platform_metrics,
    read_actions,
    read_metrics,
    read_traces,
)
from marketsim.lab.stats import smoothing_window

REVENUE_PNG = "revenue.png"
MARKET_DAY_PNG = "market_day.png"
ACTION_HEATMAP_PNG = "focal_action_heatmap.png"
ACTION_MAP_PNG = "focal_action_map.png"
LEARNING_PNG = "learning.png"
LEARNING_CURVE_PNG = "learning_curve.png"
REFINER_GAIN_PNG = "refiner_gain.png"
POLICY_EVOLUTION_PNG = "policy_evolution.png"
FIGURES = (
    REVENUE_PNG,
    MARKET_DAY_PNG,
    ACTION_HEATMAP_PNG,
    ACTION_MAP_PNG,
    LEARNING_PNG,
    LEARNING_CURVE_PNG,
    REFINER_GAIN_PNG,
    POLICY_EVOLUTION_PNG,
)
POLICY_BLOCKS = 5  # blocks of episodes in the policy-evolution figure


def write_report(run_dir: str | Path) -> Path:
    """Write ``report.md`` and its figures into ``run_dir``.

    Returns:
        The path of ``report.md``.

    Raises:
        FileNotFoundError: ``run_dir`` has no ``config.yaml`` (it is not a run folder).
    """
    run_dir = Path(run_dir)
    config_path = run_dir / CONFIG_FILE
    if not config_path.exists():
        raise FileNotFoundError(f"{run_dir} is not a run folder (no {CONFIG_FILE})")
    config = yaml.safe_load(config_path.read_text(encoding="utf-8"))
    metrics = read_metrics(run_dir)
    traces = read_traces(run_dir)
    platforms = list(config["platforms"])
    focal = config["focal"]
    order = [focal] + [p for p in platforms if p != focal]
    episodes = sorted(metrics["episode"].astype(int).unique())

    learners = [p for p in platforms if config["platforms"][p].get("learn")]

    lines = [f"# Run report: {config['name']}", ""]
    lines += _scenario_summary(config, len(episodes))
    evaluation = read_evaluation(run_dir)
    if learners or not evaluation.empty:
        lines += ["", "## Greedy evaluation", ""]
        lines += evaluation_section(run_dir, evaluation, len(episodes))
    if metrics.empty:
        lines += ["", "No episode finished, so there is nothing to report yet.", ""]
        return _write(run_dir, lines)

    lines += ["", "## Result" + (" over the training episodes" if learners else ""), ""]
    lines += _headline(config, metrics, order, len(episodes))
    faults = read_faults(run_dir)
    lines += faults_section(faults)
    if learners:
        lines += [
            "",
            "Training episodes explore (noisy actions) while they learn; the greedy evaluation",
            "above is the measure of the trained policy.",
        ]
        lines += _learning_sections(run_dir, metrics, learners, traces)
        if len(learners) >= 2:
            lines += ["", multi_learner_section(run_dir).rstrip()]

    lines += ["", "## Daily revenue over episodes", ""]
    labels = {p: _agent_label(config["platforms"][p]) for p in order}
    figures.revenue_figure(run_dir / REVENUE_PNG, metrics, order, labels)
    lines += [
        f"![Daily revenue per platform and episode]({REVENUE_PNG})",
        "",
        "Each point is one day (episode); episode e faces the same order arrivals in every run",
        "with the same seed, whatever the policies, so runs compare episode by episode.",
    ]

    if traces is not None and int(traces["episodes"]) > 0:
        grid, reorder = figures.grid_of_traces(traces)
        n_ep = int(traces["episodes"])
        lines += ["", "## The market over the day", ""]
        figures.market_day_figure(run_dir / MARKET_DAY_PNG, traces, order)
        lines += [
            f"![Supply, demand and match rate over the day]({MARKET_DAY_PNG})",
            "",
            f"Means over {n_ep} episode(s), per {float(traces['interval_minutes']):g}-minute "
            "interval. Supply: online drivers per",
            "platform. Demand: orders per type in the interval (all cells), and those served.",
            "Match rate: matched idle drivers / idle drivers, pooled over episodes.",
        ]
        learns = bool(config["platforms"][focal].get("learn", False))
        actions = (traces["focal_action_last"] if learns else traces["focal_action"])[:, reorder]
        which = "in the last episode" if learns else f"mean over {n_ep} episode(s)"
        agent = _agent_label(config["platforms"][focal])
        lines += ["", f"## The focal platform's policy ({focal}: {agent})", ""]
        figures.action_heatmap_figure(
            run_dir / ACTION_HEATMAP_PNG,
            grid,
            actions,
            float(traces["interval_minutes"]),
            f"{focal} ({agent}): discount ratio per interval and cell\n({which})",
        )
        figures.action_map_figure(
            run_dir / ACTION_MAP_PNG,
            grid,
            actions.mean(axis=0),
            f"{focal}: discount ratio per cell, mean over the day\n({which})",
        )
        lines += [
            f"![Focal action per interval and cell]({ACTION_HEATMAP_PNG})",
            "",
            "Share of the platform's idle drivers with the discount option on, per interval",
            "(x, hour of day) and cell (y, ordered by ring level, the centre at the bottom;",
            "white lines separate the rings). Yellow: near 1, purple: near 0.",
            "",
            f"![Focal action per cell]({ACTION_MAP_PNG})",
            "",
            "The same action averaged over the day, per H3 cell.",
        ]

    stats = _stat_columns(metrics)
    if stats:
        lines += ["", "## Learning statistics", ""]
        figures.learning_figure(run_dir / LEARNING_PNG, metrics, stats, order)
        lines += [
            f"![Learning statistics per episode]({LEARNING_PNG})",
            "",
            "Statistics the agents reported at the end of each episode "
            f"({', '.join(f'`{s}`' for s in stats)}).",
        ]

    lines += [
        "",
        "## Files",
        "",
        f"- `{CONFIG_FILE}`: the resolved scenario (`marketsim run {CONFIG_FILE}` repeats it).",
        f"- `{METRICS_FILE}`: one row per episode and platform (columns: `docs/outputs.md`).",
        f"- `{TRACES_FILE}`: the per-interval curves behind the figures.",
    ]
    if learners:
        lines += [
            f"- `{ACTIONS_DIR}/<platform>.npy`: the learning platforms' actions per episode, "
            "interval and cell.",
            "- `checkpoints/`: the last two checkpoints "
            "(`marketsim run --out DIR --resume` continues the run).",
        ]
    if not evaluation.empty:
        lines.append(f"- `{EVALUATION_FILE}`: one row per evaluation day, seat and policy.")
    if not faults.empty:
        lines.append(
            f"- `{FAULTS_FILE}`: one row per fault; `{LOGS_DIR}/`: the out-of-process agents' "
            "stderr."
        )
    lines.append("")
    return _write(run_dir, lines)


# --------------------------------------------------------------------------- learning


def _learning_sections(
    run_dir: Path,
    metrics: pd.DataFrame,
    learners: list[str],
    traces: dict[str, np.ndarray] | None,
) -> list[str]:
    lines: list[str] = []
    n = metrics["episode"].nunique()
    window = smoothing_window(n)
    lines += ["", "## Learning curves", ""]
    figures.learning_curve_figure(run_dir / LEARNING_CURVE_PNG, metrics, learners, window)
    lines.append(f"![Episode revenue of the learning platforms]({LEARNING_CURVE_PNG})")
    lines.append("")
    for p in learners:
        last = platform_metrics(metrics, p).iloc[-window:]
        own = _mean(last, "revenue")
        ref = _mean(last, REFERENCE_COLUMN)
        lines.append(
            f"- {p}: over the last {len(last)} training episode(s) {fmt.num(own)} per day "
            f"(exploring), always_accept on the same seeds {fmt.num(ref)}."
        )
    lines += [
        "",
        "Points: each training episode's revenue; lines: moving averages over the last "
        f"{window} episode(s). Dashed: the always-accept level, what the platform earns on the",
        "same episode seed when every learning platform plays always_accept instead (the column",
        f"`{REFERENCE_COLUMN}` of `{METRICS_FILE}`, one rule-based day per episode).",
    ]

    gains = {p: _refiner_gains(metrics, p) for p in learners}
    refiners = [p for p in learners if len(gains[p])]
    if refiners:
        lines += ["", "## The refiner's Q gain", ""]
        figures.refiner_gain_figure(run_dir / REFINER_GAIN_PNG, metrics, refiners, window)
        lines.append(f"![Critic value gained by refining the actor's action]({REFINER_GAIN_PNG})")
        lines.append("")
        for p in refiners:
            if len(gains[p]):
                lines.append(
                    f"- {p}: mean gain {fmt.num(_mean_of(gains[p]))} fare units per interval "
                    f"(last {min(window, len(gains[p]))} episode(s): "
                    f"{fmt.num(_mean_of(gains[p][-window:]))})."
                )
        lines += [
            "",
            "`q_refined - q_actor` per episode: the episode's mean critic value of the refined",
            "action minus that of the actor's action (fare units, the critic's estimate of the",
            "day's remaining revenue). Positive: the refiner found actions the critic prefers.",
        ]

    if traces is not None and "cells" in traces:
        blocks = _policy_blocks(run_dir, learners)
        if blocks:
            grid, reorder = figures.grid_of_traces(traces)
            lines += ["", "## Policy evolution", ""]
            figures.policy_evolution_figure(
                run_dir / POLICY_EVOLUTION_PNG,
                grid,
                {p: [(a, b, m[:, reorder]) for a, b, m in v] for p, v in blocks.items()},
                float(traces["interval_minutes"]),
            )
            lines += [
                f"![Policy per block of training episodes]({POLICY_EVOLUTION_PNG})",
                "",
                "The learning platforms' actions (discount ratio per interval and cell, as",
                "played, exploration noise included) averaged over consecutive blocks of",
                "training episodes, as in the paper's figure of policy evolution: x = hour of",
                "day, y = cells by ring level with the centre at the bottom. Yellow: near 1,",
                "purple: near 0.",
            ]
    return lines


def _policy_blocks(
    run_dir: Path, learners: list[str]
) -> dict[str, list[tuple[int, int, np.ndarray]]]:
    """Per learner, (first episode, last episode, (T, N) mean action) of up to 5 blocks."""
    out = {}
    for p in learners:
        actions = read_actions(run_dir, p)
        if actions is None or len(actions) == 0:
            continue
        n = len(actions)
        edges = np.linspace(0, n, min(POLICY_BLOCKS, n) + 1).round().astype(int)
        out[p] = [
            (int(a), int(b) - 1, actions[a:b].astype(np.float64).mean(axis=0))
            for a, b in zip(edges[:-1], edges[1:], strict=True)
        ]
    return out


# --------------------------------------------------------------------------- text


def _scenario_summary(config: dict[str, Any], n_episodes: int) -> list[str]:
    market = config["market"]
    horizon = market.get("horizon")
    fares = market.get("fares") or {}
    fare_text = ", ".join(f"{k} {v}" for k, v in fares.items()) or "the profile's"
    profile = str(market["profile"])
    return [
        f"- Market: profile `{Path(profile).name if '/' in profile else profile}`, "
        f"{'the whole day' if horizon is None else interval_text(profile, horizon)}, "
        f"matching `{market['matching']}`, patience {market['patience']} interval(s), "
        f"fares: {fare_text}.",
        f"- Lineup: {_lineup(config)}.",
        f"- Seed {config['seed']}; {n_episodes} episode(s) recorded.",
    ]


def _lineup(config: dict[str, Any]) -> str:
    parts = []
    for platform, cfg in config["platforms"].items():
        mark = " (focal)" if platform == config["focal"] else ""
        parts.append(f"{platform}{mark} `{_agent_label(cfg)}`")
    return "; ".join(parts)


def _agent_label(cfg: dict[str, Any]) -> str:
    """``kind(param=value, ...)`` with the parameters set away from the agent's defaults
    (config.yaml lists them all), and ", learning" for a learning platform."""
    params = _non_default_params(cfg["agent"], cfg.get("params") or {})
    text = cfg["agent"]
    if params:
        text += "(" + ", ".join(f"{k}={v}" for k, v in params.items()) + ")"
    if cfg.get("learn"):
        text += ", learning"
    return text


def _non_default_params(kind: str, params: dict[str, Any]) -> dict[str, Any]:
    try:
        defaults = agents.param_defaults(kind)
    except (ImportError, ValueError):  # an agent kind this install lacks: show everything
        return params
    shown = {}
    for name, value in params.items():
        default = defaults.get(name, inspect.Parameter.empty)
        if isinstance(default, tuple):
            default = list(default)
        # A lone parameter is shown even at its default: "fixed_ratio(ratio=0.3)" says more.
        if value != default or len(params) == 1:
            shown[name] = value
    return shown


def _headline(
    config: dict[str, Any], metrics: pd.DataFrame, order: list[str], n_episodes: int
) -> list[str]:
    focal = config["focal"]
    table = [
        "| platform | agent | mean daily revenue | ± std | match rate | share of matches |",
        "|---|---|---:|---:|---:|---:|",
    ]
    summary: dict[str, dict[str, float]] = {}
    for platform in order:
        mine = platform_metrics(metrics, platform)
        revenue = _values(mine, "revenue")
        summary[platform] = {
            "mean": _mean_of(revenue),
            "std": float(np.std(revenue, ddof=1)) if len(revenue) > 1 else math.nan,
            "match_rate": _mean(mine, "match_rate"),
            "share": _mean(mine, "share"),
        }
        s = summary[platform]
        name = f"**{platform}** (focal)" if platform == focal else platform
        agent = _agent_label(config["platforms"][platform])
        cells = [
            f"**{fmt.num(s['mean'])}**" if platform == focal else fmt.num(s["mean"]),
            fmt.num(s["std"]),
            fmt.pct(s["match_rate"]),
            fmt.pct(s["share"]),
        ]
        table.append(f"| {name} | `{agent}` | " + " | ".join(cells) + " |")
    f = summary[focal]
    rank = 1 + sum(summary[p]["mean"] > f["mean"] for p in order if p != focal)
    sentence = (
        f"**{focal}** (`{_agent_label(config['platforms'][focal])}`) earns "
        f"**{fmt.num(f['mean'])}** per day"
        + (f" (± {fmt.num(f['std'])} std)" if not math.isnan(f["std"]) else "")
        + f" over {n_episodes} episode(s): rank {rank} of {len(order)} by revenue, "
        f"{fmt.pct(f['share'])} of all matches, idle-driver match rate {fmt.pct(f['match_rate'])}."
    )
    notes = [
        "",
        f"Revenue in {REVENUE_UNIT}, summed over the day; ± is the standard deviation over",
        "episodes. Match rate: matched idle drivers / idle drivers over the day. Share: the",
        "platform's matches / all platforms' matches. Means over episodes.",
    ]
    return [sentence, "", *table, *notes]


def _write(run_dir: Path, lines: list[str]) -> Path:
    path = run_dir / REPORT_FILE
    write_text_atomic(path, "\n".join(lines).rstrip() + "\n")
    return path


def _values(metrics: pd.DataFrame, key: str) -> np.ndarray:
    """A column's numbers as floats, empty cells left out (none if the column is absent)."""
    if key not in metrics:
        return np.empty(0)
    return pd.to_numeric(metrics[key], errors="coerce").dropna().to_numpy(dtype=float)


def _mean(metrics: pd.DataFrame, key: str) -> float:
    return _mean_of(_values(metrics, key))


def _mean_of(values: np.ndarray) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def _refiner_gains(metrics: pd.DataFrame, platform: str) -> np.ndarray:
    """``q_refined - q_actor`` per episode a learner refined (none for a plain DDPG)."""
    mine = platform_metrics(metrics, platform)
    if "q_refined" not in mine or "q_actor" not in mine:
        return np.empty(0)
    mine = mine[mine["q_refined"].notna() & mine["q_actor"].notna()]
    return (mine["q_refined"] - mine["q_actor"]).to_numpy(dtype=float)


def _stat_columns(metrics: pd.DataFrame) -> list[str]:
    """Numeric columns agents added beyond the documented ones (not all empty)."""
    runner_columns = set(RUNNER_COLUMNS)
    return [
        key
        for key in metrics.columns
        if key not in runner_columns
        and pd.api.types.is_numeric_dtype(metrics[key])
        and metrics[key].notna().any()
    ]
