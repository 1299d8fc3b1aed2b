"""The run report's section for markets where several platforms learn at once.

``multi_learner_section(run_dir)`` returns Markdown (and writes two PNGs into ``run_dir``)
answering what the learners did to each other and to the market over training:

- each platform's daily revenue per training episode, against what it earns on the same
  episode seed in the **all-0.3 market** (every platform ``fixed_ratio`` 0.3, the paper's
  rivals' policy): the baseline with nobody learning;
- each platform's mean action (discount ratio) per episode: the learners' from
  ``actions/<platform>.npy``, the rules' from their parameters;
- the market's service rate per episode against the all-0.3 market on the same seeds.

The all-0.3 days are played by the run itself, one rule-based day per training episode on its
episode seed (``training.References``), into ``metrics.csv``'s ``ALL_FIXED_COLUMNS``; this
section only reads them. ``marketsim.lab.reports.run.write_report`` includes the section for
every run with two or more learning platforms.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from marketsim import plots
from marketsim.lab.reports import formatting as fmt
from marketsim.lab.rundir import (
    ALL_FIXED_COLUMNS,
    ALL_FIXED_RATIO,
    read_actions,
    read_config,
    read_metrics,
)
from marketsim.lab.stats import smooth, smoothing_window

BASELINE_RATIO = ALL_FIXED_RATIO
REVENUE_PNG = "multi_learner_revenue.png"
ACTION_PNG = "multi_learner_action.png"


def multi_learner_section(run_dir: str | Path) -> str:
    """The Markdown section (heading included) and its figures, for a run folder.

    Raises:
        FileNotFoundError: ``run_dir`` is not a run folder.
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    metrics = read_metrics(run_dir)
    platforms = list(config["platforms"])
    learners = [p for p in platforms if config["platforms"][p].get("learn")]
    lines = ["## Several learners at once", ""]
    episodes = sorted(int(e) for e in metrics["episode"].unique())
    if not episodes:
        return "\n".join([*lines, "No training episode finished yet."]) + "\n"

    base_revenue, base_service_rate = ALL_FIXED_COLUMNS
    revenue = {p: _series(metrics, p, "revenue", episodes) for p in platforms}
    baseline = {p: _series(metrics, p, base_revenue, episodes) for p in platforms}
    service = _series(metrics, platforms[0], "service_rate", episodes)
    base_service = _series(metrics, platforms[0], base_service_rate, episodes)
    action = {
        p: _mean_action(run_dir, config["platforms"][p], p, len(episodes), read_actions)
        for p in platforms
    }
    on_share = {p: _on_share(metrics, p, episodes) for p in platforms}

    n = len(episodes)
    window = max(1, min(n // 4, 20)) if n >= 4 else n  # "first" and "last" blocks
    first, last = slice(0, window), slice(n - window, n)
    names = ", ".join(f"{p} (`{config['platforms'][p]['agent']}`)" for p in learners)
    lines.append(
        f"{len(learners)} platforms learn at the same time: {names}; the others follow their "
        f"rules. Below, every platform over the {n} training episodes (exploring), against the "
        f"**all-{BASELINE_RATIO} market**: the same days (episode seeds) with every platform at "
        f"`fixed_ratio` {BASELINE_RATIO}, nobody learning. First / last: means over the first "
        f"and last {window} episode(s)."
    )
    lines.append("")
    lines += [
        "| platform | agent | revenue, first | revenue, last | all-0.3, last | last vs all-0.3 "
        "| mean action, first | mean action, last | option on, last |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in platforms:
        agent = config["platforms"][p]["agent"] + (", learning" if p in learners else "")
        own_last = _mean(revenue[p][last])
        base_last = _mean(baseline[p][last])
        change = 100.0 * (own_last - base_last) / base_last if base_last else math.nan
        cells = [
            f"**{p}**" if p in learners else p,
            f"`{agent}`",
            fmt.num(_mean(revenue[p][first])),
            fmt.num(own_last),
            fmt.num(base_last),
            fmt.signed(change, "%"),
            fmt.num(_mean(action[p][first])),
            fmt.num(_mean(action[p][last])),
            fmt.pct(_mean(on_share[p][last])),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    total_last = sum(_mean(revenue[p][last]) for p in platforms)
    total_base = sum(_mean(baseline[p][last]) for p in platforms)
    lines += [
        "",
        f"The market over the last {window} episode(s): service rate "
        f"{fmt.pct(_mean(service[last]))} against {fmt.pct(_mean(base_service[last]))} in the "
        f"all-{BASELINE_RATIO} market on the same days (first {window}: "
        f"{fmt.pct(_mean(service[first]))}); all platforms' revenue {fmt.num(total_last)} per day "
        f"against {fmt.num(total_base)}.",
        "",
    ]

    smooth_window = smoothing_window(n)
    x = np.array(episodes) + 1
    _revenue_figure(
        run_dir / REVENUE_PNG, x, platforms, learners, revenue, baseline, smooth, smooth_window
    )
    _action_figure(
        run_dir / ACTION_PNG,
        x,
        platforms,
        learners,
        action,
        service,
        base_service,
        smooth,
        smooth_window,
    )
    lines += [
        f"![Revenue per platform against the all-0.3 market]({REVENUE_PNG})",
        "",
        "Each platform's daily revenue per training episode minus what it earns on the same "
        f"day in the all-{BASELINE_RATIO} market (points; lines: moving averages over "
        f"{smooth_window}). Above 0: the platform gains from the learners' policies (its own, "
        "if it learns); below 0: it loses. Learners are drawn thicker.",
        "",
        f"![Mean action per platform and the market's service rate]({ACTION_PNG})",
        "",
        "Left: mean discount ratio per episode (learners: the actions played, exploration "
        "noise included, averaged over intervals and cells; rules: their constant ratio, or "
        "the share of online drivers with the option on for the threshold rule). Right: the "
        f"market's service rate (orders served / orders) against the all-{BASELINE_RATIO} "
        "market on the same days.",
        "",
        "Option on: mean drivers with the discount option on / mean online drivers. Revenue "
        "in fare units per day. Learners are in bold.",
    ]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- helpers


def _series(metrics: pd.DataFrame, platform: str, key: str, episodes: list[int]) -> np.ndarray:
    """A platform's column over ``episodes`` as floats (NaN where missing or empty)."""
    mine = metrics[metrics["platform"] == platform]
    if key not in mine:
        return np.full(len(episodes), np.nan)
    values = pd.to_numeric(mine[key], errors="coerce").set_axis(mine["episode"].astype(int))
    return values.reindex(episodes).to_numpy(dtype=float)


def _mean_action(
    run_dir: Path, cfg: dict[str, Any], platform: str, n: int, read_actions: Any
) -> np.ndarray:
    """Per episode, the platform's mean discount ratio (see the figure's caption)."""
    if cfg.get("learn"):
        actions = read_actions(run_dir, platform)
        if actions is not None and len(actions):
            means = actions.astype(np.float64).reshape(len(actions), -1).mean(axis=1)
            out = np.full(n, np.nan)
            out[: min(n, len(means))] = means[:n]
            return out
    if cfg["agent"] == "always_accept":
        return np.ones(n)
    if cfg["agent"] == "fixed_ratio":
        return np.full(n, float((cfg.get("params") or {}).get("ratio", BASELINE_RATIO)))

    metrics = read_metrics(run_dir)
    episodes = sorted(int(e) for e in metrics["episode"].unique())[:n]
    return _on_share(metrics, platform, episodes)


def _on_share(metrics: pd.DataFrame, platform: str, episodes: list[int]) -> np.ndarray:
    """Per episode, the platform's mean share of online drivers with the option on."""
    on = _series(metrics, platform, "option_on", episodes)
    return on / _series(metrics, platform, "online_drivers", episodes)


def _revenue_figure(
    path: Path,
    x: np.ndarray,
    platforms: list[str],
    learners: list[str],
    revenue: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray],
    smooth: Any,
    window: int,
) -> None:
    fig = plots.new_figure(9.0, 5.0)
    ax = fig.add_subplot()
    for k, p in enumerate(platforms):
        colour = f"C{k}"
        width = 2.6 if p in learners else 1.2
        label = f"{p} (learning)" if p in learners else p
        # The same day in both markets (common random numbers): the difference removes the
        # day's demand, which moves every platform's revenue by far more than policies do.
        gain = revenue[p] - baseline[p]
        ax.plot(x, gain, "o", color=colour, markersize=2.5, alpha=0.3)
        ax.plot(x, smooth(gain, window), color=colour, linewidth=width, label=label)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("training episode (day)")
    ax.set_ylabel("revenue minus all-0.3 market's (fare units / day)")
    ax.set_title(f"Each platform's revenue against the all-{BASELINE_RATIO} market, same days")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    plots.save_figure(fig, path)


def _action_figure(
    path: Path,
    x: np.ndarray,
    platforms: list[str],
    learners: list[str],
    action: dict[str, np.ndarray],
    service: np.ndarray,
    base_service: np.ndarray,
    smooth: Any,
    window: int,
) -> None:
    fig = plots.new_figure(11.0, 4.2)
    action_ax, service_ax = fig.subplots(1, 2)
    for k, p in enumerate(platforms):
        width = 2.6 if p in learners else 1.2
        label = f"{p} (learning)" if p in learners else p
        action_ax.plot(x, action[p], color=f"C{k}", linewidth=width, label=label)
    action_ax.set_ylim(0, 1.02)
    action_ax.set_xlabel("training episode (day)")
    action_ax.set_ylabel("mean discount ratio")
    action_ax.set_title("Mean action per platform")
    action_ax.legend(fontsize=8)
    service_ax.plot(x, service, "o", color="C0", markersize=2.5, alpha=0.35)
    service_ax.plot(x, smooth(service, window), color="C0", linewidth=2.2, label="this run")
    service_ax.plot(
        x,
        smooth(base_service, window),
        color="black",
        linestyle="--",
        linewidth=1.4,
        label=f"all-{BASELINE_RATIO} market, same days",
    )
    service_ax.set_xlabel("training episode (day)")
    service_ax.set_ylabel("service rate (served / orders)")
    service_ax.set_title("The market's service rate")
    service_ax.legend(fontsize=8)
    for ax in (action_ax, service_ax):
        ax.grid(alpha=0.3)
    plots.save_figure(fig, path)


def _mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan
