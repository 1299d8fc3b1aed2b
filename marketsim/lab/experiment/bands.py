"""The experiment figures' numbers: episode x seed tables and the curves drawn from them.

``seed_table`` turns the ``results`` frame (one row per variant, seed and training episode,
``marketsim.lab.experiment.figures``) into one variant's column as an episode x seed table;
``paired_improvement`` compares two variants day by day on such tables. ``summary`` reduces a
table to a curve: the mean over seeds, its 25-75% band and, for a run longer than
``LONG_RUN`` episodes, each seed's trailing moving average over ``stats.smoothing_window``
episodes first. ``draw_band`` and the helpers below it draw that curve the same way in every
figure (a variant's colour, whole episodes on the x axis, the title's phrases).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

from marketsim.lab.stats import smooth, smoothing_window

LONG_RUN = 50  # more episodes than this: curves are smoothed (the raw mean drawn faintly)
FEW_EPISODES = 20  # at most this many episodes: points are marked (one episode is a point)


def seed_table(results: pd.DataFrame, variant: str, column: str) -> pd.DataFrame:
    """One variant's ``column`` as a table: one row per episode present, one column per seed.

    Rows are the episodes (0-based, sorted) that any seed of the variant has; a seed lacking an
    episode, or a NaN value, is NaN. A column absent from ``results`` is all NaN; a variant
    absent gives an empty table.
    """
    mine = results[results["variant"] == variant]
    values = (
        pd.to_numeric(mine[column], errors="coerce")
        if column in mine
        else pd.Series(np.nan, index=mine.index)
    )
    frame = pd.DataFrame(
        {"episode": mine["episode"].astype(int), "seed": mine["seed"], "value": values}
    )
    table = frame.groupby(["episode", "seed"])["value"].mean().unstack("seed")
    return table.sort_index().astype(np.float64)


def paired_improvement(
    results: pd.DataFrame, a: str, b: str, column: str = "revenue"
) -> pd.DataFrame:
    """Improvement of variant ``a`` over ``b`` in percent, ``100 * (a / b - 1)``, per day.

    Both variants play the same day on the same (seed, episode), so the ratio is taken there,
    before any mean. Returns a table episode x seed over the (episode, seed) pairs both
    variants have; a NaN on either side, or ``b`` zero, is NaN.
    """
    mine, theirs = seed_table(results, a, column), seed_table(results, b, column)
    mine, theirs = mine.align(theirs, join="inner")
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = 100.0 * (mine / theirs - 1.0)
    return gain.replace([np.inf, -np.inf], np.nan)


def row_quantiles(values: np.ndarray, qs: Sequence[float]) -> list[np.ndarray]:
    """Each row's quantiles over its finite values (numpy's linear rule); NaN for an empty row.

    ``np.nanpercentile`` does the same one row at a time when a NaN is present, which is slow
    for a thousand episodes.
    """
    if values.shape[1] == 0:
        return [np.full(len(values), np.nan) for _ in qs]
    ordered = np.sort(np.where(np.isfinite(values), values, np.nan), axis=1)  # NaNs last
    counts = np.isfinite(ordered).sum(axis=1)
    last = np.maximum(counts - 1, 0)  # index of each row's largest value
    rows = np.arange(len(ordered))
    out = []
    for q in qs:
        pos = q * last
        below = np.floor(pos).astype(int)
        above = np.minimum(below + 1, last)
        low, high = ordered[rows, below], ordered[rows, above]
        result = low + (pos - below) * (high - low)
        result[counts == 0] = np.nan
        out.append(result)
    return out


def summary(
    table: pd.DataFrame, smoothed: bool | None = None, *, band: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, int]:
    """(x, mean, raw mean, band low, band high, window) of an episode x seed table.

    x counts episodes from 1. With ``smoothed`` (default: more than ``LONG_RUN`` rows) each
    seed's column is smoothed first (``window`` > 1); ``raw mean`` is the mean of the raw
    values. The band (25% and 75% over seeds) is None when not asked for or when no episode
    has two seeds' values; it is NaN at an episode with fewer than two.
    """
    x = table.index.to_numpy(dtype=int) + 1
    values = table.to_numpy(dtype=np.float64)
    if smoothed is None:
        smoothed = len(table) > LONG_RUN
    window = smoothing_window(len(table)) if smoothed else 1
    with warnings.catch_warnings():  # an episode with no value at all: NaN, as meant
        warnings.simplefilter("ignore", category=RuntimeWarning)
        raw = np.nanmean(values, axis=1) if values.size else np.full(len(x), np.nan)
        if window > 1:
            values = np.column_stack([smooth(col, window) for col in values.T])
        mean = np.nanmean(values, axis=1) if values.size else np.full(len(x), np.nan)
        counts = np.isfinite(values).sum(axis=1)
        if band and counts.size and counts.max() >= 2:
            low, high = row_quantiles(values, (0.25, 0.75))
            low[counts < 2] = np.nan
            high[counts < 2] = np.nan
        else:
            low = high = None
    return x, mean, raw, low, high, window


def has_values(table: pd.DataFrame) -> bool:
    return bool(np.isfinite(table.to_numpy(dtype=np.float64)).any())


# --------------------------------------------------------------------------- drawing helpers


def variant_colour(variants: Sequence[str], variant: str) -> str:
    """The variant's colour: fixed by its place in the experiment, the same in every figure."""
    return f"C{list(variants).index(variant) % 10}"


def draw_band(
    ax: Axes,
    table: pd.DataFrame,
    *,
    colour: str,
    label: str,
    band: bool = True,
) -> int:
    """Draw a table's mean over seeds (and its 25-75% band): returns the smoothing window."""
    x, mean, raw, low, high, window = summary(table, band=band)
    marker = "o" if len(x) <= FEW_EPISODES else None
    if window > 1:
        ax.plot(x, raw, color=colour, linewidth=0.8, alpha=0.3)
    ax.plot(
        x,
        mean,
        color=colour,
        linewidth=2.0,
        marker=marker,
        markersize=3.5,
        label=label,
    )
    if band and low is not None and high is not None:
        if len(x) == 1:  # a band of one episode is a bar
            ax.errorbar(
                x, mean, yerr=[mean - low, high - mean], fmt="none", ecolor=colour, capsize=4
            )
        else:
            ax.fill_between(x, low, high, color=colour, alpha=0.2, linewidth=0)
    return window


def finish(ax: Axes, ylabel: str, results: pd.DataFrame, *, legend: bool = True) -> None:
    """Label, grid, legend, and whole episodes on the x axis (the same on axes sharing it)."""
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    episodes = pd.unique(results["episode"])
    if len(episodes) == 1:  # one episode: its number alone, not fractions of it
        day = int(episodes[0]) + 1
        ax.set_xlim(day - 0.5, day + 0.5)
        ax.set_xticks([day])
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")


def note(ax: Axes, text: str) -> None:
    """Say on an empty panel why it is empty."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="grey")


def seeds_phrase(results: pd.DataFrame, *, band: bool = True) -> str:
    n = int(results["seed"].nunique())
    if n <= 1:
        return "one seed"
    return f"mean over {n} seeds" + (", 25-75% band" if band else "")


def smoothing_phrase(window: int) -> str:
    return f"; moving average over {window} episodes, raw mean faint" if window > 1 else ""
