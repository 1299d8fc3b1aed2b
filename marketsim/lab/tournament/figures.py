"""The tournament report's figures: the ranking, the heatmaps of cross-play, seats and
welfare, and the learning curves of the entrants that trained.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.ticker import MaxNLocator

from marketsim import plots
from marketsim.lab.stats import smooth, smoothing_window
from marketsim.lab.tournament.standings import Standing


def ranking_figure(path: Path, table: list[Standing], reference: str) -> None:
    names = [s.entrant for s in table][::-1]  # best at the top
    fig = plots.new_figure(8.5, 1.0 + 0.45 * len(names))
    revenue_ax, diff_ax = fig.subplots(1, 2, sharey=True)
    y = np.arange(len(names))
    stand = {s.entrant: s for s in table}
    revenue_ax.barh(y, [stand[n].mean_revenue for n in names], color="C0")
    revenue_ax.set_yticks(y, names)
    revenue_ax.set_xlabel("mean daily focal revenue (fare units)")
    revenue_ax.set_title("Mean focal revenue")
    for k, n in enumerate(names):
        vs = stand[n].vs_reference
        if vs is None:
            diff_ax.plot([0], [k], "D", color="black")
            continue
        colour = "C2" if vs.low > 0 else "C3" if vs.high < 0 else "C7"
        diff_ax.errorbar(
            vs.mean,
            k,
            xerr=[[vs.mean - vs.low], [vs.high - vs.mean]],
            fmt="o",
            color=colour,
            capsize=4,
        )
    diff_ax.axvline(0.0, color="black", linewidth=0.8)
    diff_ax.set_xlabel(f"difference to {reference} (fare units / day)")
    diff_ax.set_title("Paired difference, 95% bootstrap CI")
    for ax in (revenue_ax, diff_ax):
        ax.grid(alpha=0.3, axis="x")
    plots.save_figure(fig, path)


def heatmaps(
    path: Path,
    panels: list[tuple[np.ndarray, str, str, str]],
    rows: Sequence[str],
    cols: Sequence[str],
    xlabel: str,
) -> None:
    width = 1.6 + len(panels) * (1.4 + 1.1 * len(cols))
    fig = plots.new_figure(max(6.0, width), 1.4 + 0.5 * len(rows))
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    for ax, (values, title, cmap, pattern) in zip(axes, panels, strict=True):
        finite = values[np.isfinite(values)]
        if cmap == "RdBu" and finite.size:
            bound = float(np.abs(finite).max()) or 1.0
            vmin, vmax = -bound, bound
        else:
            vmin = float(finite.min()) if finite.size else 0.0
            vmax = float(finite.max()) if finite.size else 1.0
        image = ax.imshow(
            np.ma.masked_invalid(values), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto"
        )
        ax.set_xticks(range(len(cols)), cols, rotation=20, ha="right")
        ax.set_yticks(range(len(rows)), rows)
        ax.set_xlabel(xlabel)
        ax.set_title(title)
        for i in range(len(rows)):
            for j in range(len(cols)):
                v = values[i, j]
                if np.isfinite(v):
                    ax.text(
                        j,
                        i,
                        pattern.format(v),
                        ha="center",
                        va="center",
                        fontsize=8,
                        color=_text_colour(cmap, float(image.norm(v))),
                    )
        fig.colorbar(image, ax=ax, shrink=0.8)
    plots.save_figure(fig, path)


def _text_colour(cmap: str, shade: float) -> str:
    """Black or white, whichever reads on the colour at ``shade`` (0-1) of ``cmap``."""
    r, g, b, _ = colormaps[cmap](shade)
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def seat_figure(
    path: Path, values: np.ndarray, entrants: Sequence[str], seats: Sequence[str]
) -> None:
    fig = plots.new_figure(max(6.0, 1.5 + 1.3 * len(seats) * max(1, len(entrants)) / 3), 4.2)
    ax = fig.add_subplot()
    width = 0.8 / max(len(entrants), 1)
    x = np.arange(len(seats))
    for k, e in enumerate(entrants):
        ax.bar(x - 0.4 + width * (k + 0.5), values[k], width, label=e, color=f"C{k % 10}")
    ax.set_xticks(x, seats)
    ax.set_ylabel("mean daily focal revenue (fare units)")
    ax.set_title("Focal revenue by seat")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, ncols=min(4, len(entrants)))
    plots.save_figure(fig, path)


def learning_figure(
    path: Path,
    training: dict[str, dict[str, list[list[dict[str, Any]]]]],
    learners: Sequence[str],
    backgrounds: Sequence[str],
) -> None:
    fig = plots.new_figure(10.0, 3.2 * len(learners))
    axes = fig.subplots(len(learners), 2, squeeze=False)
    for row, e in enumerate(learners):
        gain_ax, action_ax = axes[row]
        for k, b in enumerate(backgrounds):
            curves = training[e].get(b)
            if not curves:
                continue
            n = min(len(c) for c in curves)
            x = np.arange(1, n + 1)
            window = smoothing_window(n)
            # Revenue minus always_accept's in the same seat on the same day: comparable
            # across seats of different fleet sizes.
            gain = np.array(
                [[d["revenue"] - d["always_accept_revenue"] for d in c[:n]] for c in curves]
            )
            act = np.array([[d["mean_action"] for d in c[:n]] for c in curves])
            colour = f"C{k % 10}"
            mean = gain.mean(axis=0)
            gain_ax.plot(x, mean, "o", color=colour, markersize=2.5, alpha=0.35)
            gain_ax.plot(x, smooth(mean, window), color=colour, linewidth=2, label=f"vs {b}")
            action_ax.plot(x, act.mean(axis=0), color=colour, linewidth=2, label=f"vs {b}")
        gain_ax.axhline(0.0, color="black", linewidth=0.8)
        gain_ax.set_title(f"{e}: revenue minus always_accept's, per training day")
        gain_ax.set_ylabel("fare units per day")
        action_ax.set_title(f"{e}: mean discount ratio played")
        action_ax.set_ylim(0, 1.02)
        for ax in (gain_ax, action_ax):
            ax.set_xlabel("training day")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    plots.save_figure(fig, path)
