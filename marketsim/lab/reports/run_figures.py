"""The figures of a run's ``report.md``: each one PNG drawn from the run's tables.

``marketsim.lab.reports.run`` writes the text and calls these; the metrics come as the DataFrame of
``runfiles.read_metrics``, the curves of the day as the arrays of ``traces.npz``. The drawing
primitives the reports share (hex maps, action heatmaps, hour ticks) are in
``marketsim.plots``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from marketsim import plots
from marketsim.core.grid import HexGrid
from marketsim.lab.rundir import REFERENCE_COLUMN, platform_metrics
from marketsim.lab.stats import smooth


def grid_of_traces(traces: dict[str, np.ndarray]) -> tuple[HexGrid, np.ndarray]:
    """The run's grid rebuilt from ``traces.npz`` (its cells, the ring-0 cell as centre) and
    the index that puts the run's per-cell arrays in the rebuilt grid's cell order
    (``values[..., reorder]``)."""
    cells = [str(c) for c in traces["cells"]]
    rings = traces.get("ring")
    zero = np.flatnonzero(np.asarray(rings) == 0) if rings is not None else np.empty(0, int)
    grid = HexGrid.from_cells(cells, center=cells[zero[0]] if zero.size else None)
    position = {c: k for k, c in enumerate(cells)}
    return grid, np.array([position[c] for c in grid.cells])


def platform_styles(order: list[str]) -> dict[str, dict[str, Any]]:
    """One colour per platform; the focal one (first in ``order``) drawn thicker."""
    colours = [f"C{k}" for k in range(10)]
    styles = {}
    for k, platform in enumerate(sorted(order)):
        styles[platform] = {"color": colours[k % 10], "linewidth": 1.4, "label": platform}
    focal = order[0]
    styles[focal] = {**styles[focal], "linewidth": 2.8, "label": f"{focal} (focal)", "zorder": 3}
    return styles


def _days(mine: pd.DataFrame) -> np.ndarray:
    """Episodes as days counted from 1, the x axis of every per-episode figure."""
    return mine["episode"].to_numpy(dtype=int) + 1


def _column(mine: pd.DataFrame, key: str) -> np.ndarray:
    """A column as floats (NaN where empty or absent)."""
    if key not in mine:
        return np.full(len(mine), np.nan)
    return pd.to_numeric(mine[key], errors="coerce").to_numpy(dtype=float)


def revenue_figure(
    path: Path, metrics: pd.DataFrame, order: list[str], labels: dict[str, str]
) -> None:
    """Daily revenue per platform and episode (``labels``: each platform's agent)."""
    fig = plots.new_figure(8.5, 4.8)
    ax = fig.add_subplot()
    styles = platform_styles(order)
    for platform in order:
        mine = platform_metrics(metrics, platform)
        x = list(_days(mine))
        style = dict(styles[platform])
        style["label"] = f"{style['label']}: {labels[platform]}"
        ax.plot(
            x,
            list(_column(mine, "revenue")),
            marker="o",
            markersize=4 if len(x) <= 60 else 0,
            **style,
        )
    ax.set_xlabel("episode (day)")
    ax.set_ylabel("daily revenue (fare units)")
    ax.set_title("Daily revenue per platform")
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=8, loc="best")
    plots.save_figure(fig, path)


def learning_curve_figure(
    path: Path, metrics: pd.DataFrame, learners: list[str], window: int
) -> None:
    """Each learner's revenue per training episode against the always-accept level."""
    fig = plots.new_figure(8.5, 3.4 * len(learners))
    axes = np.atleast_1d(fig.subplots(len(learners), 1, sharex=True, squeeze=False)[:, 0])
    for k, (ax, p) in enumerate(zip(axes, learners, strict=True)):
        mine = platform_metrics(metrics, p)
        x = _days(mine)
        own = _column(mine, "revenue")
        ref = _column(mine, REFERENCE_COLUMN)
        colour = f"C{k}"
        ax.plot(x, own, "o", markersize=2.5, color=colour, alpha=0.35)
        ax.plot(x, smooth(own, window), color=colour, linewidth=2.2, label=f"{p} (learning)")
        ax.plot(x, ref, "o", markersize=2, color="grey", alpha=0.3)
        ax.plot(
            x,
            smooth(ref, window),
            color="black",
            linestyle="--",
            linewidth=1.4,
            label="always_accept in the seat, same seeds",
        )
        ax.set_ylabel("daily revenue (fare units)")
        ax.set_title(f"{p}: revenue per training episode (moving average over {window})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("training episode (day)")
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    plots.save_figure(fig, path)


def refiner_gain_figure(
    path: Path, metrics: pd.DataFrame, learners: list[str], window: int
) -> None:
    """``q_refined - q_actor`` per training episode of each refining learner."""
    fig = plots.new_figure(8.5, 3.6)
    ax = fig.add_subplot()
    for k, p in enumerate(learners):
        mine = platform_metrics(metrics, p)
        x = _days(mine)
        gain = _column(mine, "q_refined") - _column(mine, "q_actor")
        ax.plot(x, gain, "o", markersize=2.5, color=f"C{k}", alpha=0.35)
        ax.plot(x, smooth(gain, window), color=f"C{k}", linewidth=2.0, label=p)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("training episode (day)")
    ax.set_ylabel("q_refined - q_actor (fare units)")
    ax.set_title("Critic value gained by the refiner, per episode")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    plots.save_figure(fig, path)


def learning_figure(path: Path, metrics: pd.DataFrame, stats: list[str], order: list[str]) -> None:
    """The statistics agents reported per episode, one panel each."""
    styles = platform_styles(order)
    fig = plots.new_figure(8.5, 2.6 * len(stats))
    axes = np.atleast_1d(fig.subplots(len(stats), 1, sharex=True, squeeze=False)[:, 0])
    for ax, stat in zip(axes, stats, strict=True):
        for p in order:
            mine = platform_metrics(metrics, p)
            mine = mine[mine[stat].notna()]
            if len(mine):
                ax.plot(
                    list(_days(mine)),
                    list(_column(mine, stat)),
                    marker="o",
                    markersize=3,
                    **styles[p],
                )
        ax.set_ylabel(stat)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_title("Agent statistics per episode")
    axes[-1].set_xlabel("episode (day)")
    plots.save_figure(fig, path)


def market_day_figure(path: Path, traces: dict[str, np.ndarray], order: list[str]) -> None:
    """Supply, demand and the match rate over the day, means over the run's episodes."""
    platforms = [str(p) for p in traces["platforms"]]
    index = {p: k for k, p in enumerate(platforms)}
    minutes = float(traces["interval_minutes"])
    steps = traces["online_drivers"].shape[0]
    hours = steps * minutes / 60.0
    x = (np.arange(steps) + 0.5) * minutes / 60.0  # interval midpoints
    styles = platform_styles(order)

    fig = plots.new_figure(10.5, 9.0)
    supply, demand, rate = fig.subplots(3, 1, sharex=True)
    for p in order:
        supply.plot(x, traces["online_drivers"][:, index[p]], **styles[p])
    supply.set_ylabel("online drivers")
    supply.set_title("Supply: online drivers per platform")
    supply.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))

    for j, label in enumerate(plots.ORDER_TYPE_LABELS):
        demand.plot(x, traces["orders"][:, j], label=label, color=f"C{j}", linewidth=1.8)
    demand.plot(
        x,
        traces["served"].sum(axis=1),
        label="served (all types)",
        color="black",
        linestyle="--",
        linewidth=1.2,
    )
    demand.set_ylabel(f"orders per {minutes:g}-min interval")
    demand.set_title("Demand: orders per type (all cells)")
    demand.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))

    for p in order:
        rate.plot(x, traces["match_rate"][:, index[p]], **styles[p])
    rate.set_ylim(0, 1.02)
    rate.set_ylabel("idle-driver match rate")
    rate.set_title("Match rate: matched idle drivers / idle drivers")
    rate.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in (supply, demand, rate):
        ax.grid(alpha=0.3)
    plots.hour_ticks(rate, hours)
    plots.save_figure(fig, path)


def action_heatmap_figure(
    path: Path, grid: HexGrid, actions: np.ndarray, minutes: float, title: str
) -> None:
    """A (T, N) action per interval and cell, cells by ring level."""
    fig = plots.new_figure(9.0, 5.5)
    ax = fig.add_subplot()
    plots.action_heatmap(ax, grid, actions, minutes, title=title)
    plots.save_figure(fig, path)


def action_map_figure(path: Path, grid: HexGrid, values: np.ndarray, title: str) -> None:
    """A per-cell action on the map of H3 cells."""
    fig = plots.new_figure(7.0, 6.0)
    ax = fig.add_subplot()
    plots.hex_map(ax, grid, values, vmin=0.0, vmax=1.0, label=plots.ACTION_LABEL, title=title)
    plots.save_figure(fig, path)


def policy_evolution_figure(
    path: Path,
    grid: HexGrid,
    blocks: dict[str, list[tuple[int, int, np.ndarray]]],
    minutes: float,
) -> None:
    """Per learner, the mean action of each block of training episodes (first, last, (T, N))."""
    columns = max(len(v) for v in blocks.values())
    fig = plots.new_figure(3.4 * columns + 1.2, 3.6 * len(blocks))
    axes = fig.subplots(len(blocks), columns, squeeze=False, sharey=True)
    image = None
    for row, (p, parts) in enumerate(blocks.items()):
        for col in range(columns):
            ax = axes[row, col]
            if col >= len(parts):
                ax.set_visible(False)
                continue
            first, last, mean = parts[col]
            image = plots.action_heatmap(
                ax,
                grid,
                mean,
                minutes,
                title=f"{p}: episode{'s' if last > first else ''} {first + 1}"
                + (f"-{last + 1}" if last > first else ""),
                colorbar=False,
            )
            if col:
                ax.set_ylabel("")
    if image is not None:
        fig.colorbar(image, ax=axes, label="discount ratio", shrink=0.9)
    plots.save_figure(fig, path)
