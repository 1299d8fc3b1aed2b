"""The figures of an experiment: variants of one scenario, each trained on the same seeds.

``marketsim experiment`` gathers one row per (variant, seed, training episode) of the focal
platform into the ``results`` frame (columns ``variant``, ``seed``, ``episode`` (0-based),
``revenue``, ``always_accept_revenue``, ``gain_pct``, ``revenue_standard``,
``revenue_discount``, ``matched_1`` to ``matched_3``, ``match_rate``, ``q_actor``,
``q_refined``); each function here draws one PNG from it. Seeds are the same for every
variant, so episode e of seed s is the same market day for every variant: ``paired_improvement``
compares two variants day by day.

Curves are the mean over seeds with the 25-75% band of the seeds (no band with one seed), the
episode on the x axis counted from 1. A run longer than ``LONG_RUN`` episodes is smoothed:
each seed's series gets the trailing moving average of ``stats.smoothing_window`` episodes
before the mean and the band are taken (so the band is the spread of the seeds' moving
averages), and the raw mean is drawn faintly behind. Episodes a seed lacks and NaN values are
skipped: every statistic is over the values present.

Each ``*_figure`` writes the PNG of a ``draw_*`` that returns the ``Figure`` (the tests check
the figures without rendering them).

``refiner_steps_figure`` draws the other table, ``refiner_gain.csv`` (``marketsim.lab.
refiner_gains``): the refiner's gain per decision as boxplots, by checkpoint and K.

Length (about 610 lines): seven figures, each a ``draw_*`` and its ``*_figure``, over the
tables and band helpers they share.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from marketsim import plots
from marketsim.core.grid import HexGrid
from marketsim.lab.stats import smooth, smoothing_window

LONG_RUN = 50  # more episodes than this: curves are smoothed (the raw mean drawn faintly)
FEW_EPISODES = 20  # at most this many episodes: points are marked (one episode is a point)
EPISODE_LABEL = "training episode (day)"

LABELS: dict[str, str] = {
    "revenue": "daily revenue (fare units)",
    "always_accept_revenue": "always-accept revenue (fare units)",
    "gain_pct": "revenue vs always-accept (%)",
    "revenue_standard": "Standard revenue (fare units)",
    "revenue_discount": "Discount revenue (fare units)",
    "matched_1": "matched orders",
    "matched_2": "matched orders",
    "matched_3": "matched orders",
    "match_rate": "idle-driver match rate",
    "q_actor": "critic value of the actor's action",
    "q_refined": "critic value of the refined action",
}


# --------------------------------------------------------------------------- tables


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


def _row_quantiles(values: np.ndarray, qs: Sequence[float]) -> list[np.ndarray]:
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


def _summary(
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
            low, high = _row_quantiles(values, (0.25, 0.75))
            low[counts < 2] = np.nan
            high[counts < 2] = np.nan
        else:
            low = high = None
    return x, mean, raw, low, high, window


def _has_values(table: pd.DataFrame) -> bool:
    return bool(np.isfinite(table.to_numpy(dtype=np.float64)).any())


# --------------------------------------------------------------------------- drawing helpers


def _colour(variants: Sequence[str], variant: str) -> str:
    """The variant's colour: fixed by its place in the experiment, the same in every figure."""
    return f"C{list(variants).index(variant) % 10}"


def _draw_band(
    ax: Axes,
    table: pd.DataFrame,
    *,
    colour: str,
    label: str,
    band: bool = True,
) -> int:
    """Draw a table's mean over seeds (and its 25-75% band): returns the smoothing window."""
    x, mean, raw, low, high, window = _summary(table, band=band)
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


def _finish(ax: Axes, ylabel: str, results: pd.DataFrame, *, legend: bool = True) -> None:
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


def _note(ax: Axes, text: str) -> None:
    """Say on an empty panel why it is empty."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="grey")


def _seeds_phrase(results: pd.DataFrame, *, band: bool = True) -> str:
    n = int(results["seed"].nunique())
    if n <= 1:
        return "one seed"
    return f"mean over {n} seeds" + (", 25-75% band" if band else "")


def _smoothing_phrase(window: int) -> str:
    return f"; moving average over {window} episodes, raw mean faint" if window > 1 else ""


# --------------------------------------------------------------------------- figures


def draw_curves(
    results: pd.DataFrame,
    variants: Sequence[str],
    *,
    column: str = "revenue",
    ylabel: str | None = None,
    title: str | None = None,
    zero_line: bool = False,
) -> Figure:
    """The figure of ``curves_figure`` (variants whose ``column`` is all NaN are skipped)."""
    fig = plots.new_figure(8.5, 4.8)
    ax = fig.add_subplot()
    window = 1
    drawn = 0
    for variant in variants:
        table = seed_table(results, variant, column)
        if not _has_values(table):
            continue
        colour = _colour(variants, variant)
        window = max(window, _draw_band(ax, table, colour=colour, label=variant))
        drawn += 1
    if column == "revenue":
        reference = (
            results.groupby(["episode", "seed"])["always_accept_revenue"].mean().unstack("seed")
            if "always_accept_revenue" in results
            else pd.DataFrame()
        )
        if len(reference) and _has_values(reference):
            x, mean, *_ = _summary(reference.astype(np.float64), band=False)
            ax.plot(
                x,
                mean,
                color="black",
                linestyle="--",
                linewidth=1.4,
                label="always-accept in the seat, same days",
            )
    if zero_line:
        ax.axhline(0.0, color="black", linewidth=0.8)
    if not drawn:
        _note(ax, f"no variant has {column}")
    ax.set_xlabel(EPISODE_LABEL)
    _finish(ax, ylabel or LABELS.get(column, column), results)
    ax.set_title(
        (title or f"Focal platform: {column} per training episode")
        + f"\n({_seeds_phrase(results)}{_smoothing_phrase(window)})",
        fontsize=10,
    )
    return fig


def curves_figure(
    path: str | Path,
    results: pd.DataFrame,
    variants: Sequence[str],
    *,
    column: str = "revenue",
    ylabel: str | None = None,
    title: str | None = None,
) -> None:
    """Per variant, ``column`` per training episode: the mean over seeds with the 25-75% band.

    For ``revenue`` the always-accept level (what always-accept earns in the seat on the same
    days: the mean over seeds and variants, smoothed like the curves) is drawn dashed in black,
    unless no variant has it. Variants whose ``column`` is all NaN are left out.
    """
    plots.save_figure(
        draw_curves(results, variants, column=column, ylabel=ylabel, title=title), path
    )


def draw_gain(results: pd.DataFrame, variants: Sequence[str]) -> Figure:
    """The figure of ``gain_figure``."""
    return draw_curves(
        results,
        variants,
        column="gain_pct",
        ylabel=LABELS["gain_pct"],
        title="Focal platform: revenue gain over always-accept on the same day",
        zero_line=True,
    )


def gain_figure(path: str | Path, results: pd.DataFrame, variants: Sequence[str]) -> None:
    """Per variant, the percent gain over always-accept on the same day (``gain_pct``) per
    episode: mean over seeds with the 25-75% band and a line at 0; variants with no learner
    (gain all NaN) are left out."""
    plots.save_figure(draw_gain(results, variants), path)


def draw_improvement(results: pd.DataFrame, pairs: Sequence[tuple[str, str]]) -> Figure:
    """The figure of ``improvement_figure``: one panel per pair."""
    if not pairs:
        raise ValueError("improvement_figure: no pairs of variants to compare")
    fig = plots.new_figure(8.5, 3.4 * len(pairs))
    axes = fig.subplots(len(pairs), 1, sharex=True, squeeze=False)[:, 0]
    variants = list(dict.fromkeys(results["variant"]))
    for ax, (a, b) in zip(axes, pairs, strict=True):
        table = paired_improvement(results, a, b)
        colour = _colour(variants, a) if a in variants else "C0"
        if _has_values(table):
            window = _draw_band(ax, table, colour=colour, label=f"{a} / {b} - 1")
            subtitle = f"{_seeds_phrase(results)}{_smoothing_phrase(window)}"
        else:
            _note(ax, "no (seed, episode) with the revenue of both")
            subtitle = "nothing to compare"
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_title(f"{a} over {b}\n(per day on the same days, {subtitle})", fontsize=10)
        _finish(ax, "revenue improvement (%)", results, legend=False)
    axes[-1].set_xlabel(EPISODE_LABEL)
    return fig


def improvement_figure(
    path: str | Path, results: pd.DataFrame, pairs: Sequence[tuple[str, str]]
) -> None:
    """For each pair (a, b), the per-episode improvement of a over b in percent (the paper's
    per-episode improvement of pi-DDPG over DDPG): ``100 * (revenue_a / revenue_b - 1)`` on
    each (seed, episode), then its mean over seeds with the 25-75% band, and a line at 0. One
    panel per pair, stacked, titled "a over b".

    Raises:
        ValueError: ``pairs`` is empty.
    """
    plots.save_figure(draw_improvement(results, pairs), path)


OPERATIONS: tuple[tuple[str, str, str], ...] = (
    ("revenue_standard", "Standard revenue", LABELS["revenue_standard"]),
    ("revenue_discount", "Discount revenue", LABELS["revenue_discount"]),
    ("matched_1", f"Matched orders, {plots.ORDER_TYPE_LABELS[0]}", "matched orders per day"),
    ("matched_2", f"Matched orders, {plots.ORDER_TYPE_LABELS[1]}", "matched orders per day"),
    ("matched_3", f"Matched orders, {plots.ORDER_TYPE_LABELS[2]}", "matched orders per day"),
    ("match_rate", "Idle-driver match rate", "matched idle / idle drivers"),
)


def draw_operations(results: pd.DataFrame, variants: Sequence[str]) -> Figure:
    """The figure of ``operations_figure``: six panels, two per row."""
    fig = plots.new_figure(11.0, 9.0)
    axes = fig.subplots(3, 2, sharex=True).reshape(-1)
    window = 1
    for ax, (column, title, ylabel) in zip(axes, OPERATIONS, strict=True):
        drawn = 0
        for variant in variants:
            table = seed_table(results, variant, column)
            if not _has_values(table):
                continue
            colour = _colour(variants, variant)
            window = max(window, _draw_band(ax, table, colour=colour, label=variant, band=False))
            drawn += 1
        if not drawn:
            _note(ax, f"no {column}")
        if column == "match_rate":
            ax.set_ylim(0.0, 1.02)
        ax.set_title(title, fontsize=10)
        _finish(ax, ylabel, results, legend=False)
    for ax in axes[-2:]:
        ax.set_xlabel(EPISODE_LABEL)
    handles, labels = [], []
    for ax in axes:  # one legend for all panels: the variants, in the experiment's order
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 5))
    fig.suptitle(
        "Focal platform's operations per training episode "
        f"({_seeds_phrase(results, band=False)}{_smoothing_phrase(window)})",
        fontsize=11,
    )
    return fig


def operations_figure(path: str | Path, results: pd.DataFrame, variants: Sequence[str]) -> None:
    """How each variant earns, per training episode (mean over seeds, no band): Standard and
    Discount revenue, matched orders of each type (1 = Discount only, 2 = Standard only,
    3 = either; one panel each) and the idle-driver match rate (0-1); six panels sharing the
    episode axis, smoothed for long runs like ``curves_figure``."""
    plots.save_figure(draw_operations(results, variants), path)


def episode_blocks(n_episodes: int, blocks: int) -> list[tuple[int, int]]:
    """``blocks`` runs of consecutive episodes (first, last; 0-based, inclusive) covering
    ``n_episodes`` as evenly as possible (fewer when there are fewer episodes)."""
    if n_episodes < 1 or blocks < 1:
        return []
    parts = np.array_split(np.arange(n_episodes), min(blocks, n_episodes))
    return [(int(part[0]), int(part[-1])) for part in parts]


def _episodes_title(first: int, last: int) -> str:
    return f"episode {first + 1}" if first == last else f"episodes {first + 1}-{last + 1}"


def draw_policy(
    actions: Mapping[str, np.ndarray], grid: HexGrid, minutes: float, blocks: int = 5
) -> Figure:
    """The figure of ``policy_figure``."""
    arrays = {}
    for variant, values in actions.items():
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 3 or values.shape[2] != grid.n_cells:
            raise ValueError(
                f"policy_figure: {variant}'s actions must be (episodes, T, {grid.n_cells}), "
                f"got {values.shape}"
            )
        if values.shape[0]:
            arrays[variant] = values
    if not arrays:
        raise ValueError("policy_figure: no variant has an episode of actions")
    spans = {v: episode_blocks(a.shape[0], blocks) for v, a in arrays.items()}
    columns = 1 + max(len(s) for s in spans.values())
    fig = plots.new_figure(3.2 * columns + 1.2, 3.4 * len(arrays))
    axes = fig.subplots(len(arrays), columns, squeeze=False, sharey=True)
    image = None
    for row, (variant, values) in enumerate(arrays.items()):
        panels = [(f"{variant}: episode 1", values[0])]
        with warnings.catch_warnings():  # a (step, cell) NaN in every episode stays NaN
            warnings.simplefilter("ignore", category=RuntimeWarning)
            for first, last in spans[variant]:
                panels.append(
                    (_episodes_title(first, last), np.nanmean(values[first : last + 1], axis=0))
                )
        for col in range(columns):
            ax = axes[row, col]
            if col >= len(panels):
                ax.set_visible(False)
                continue
            title, mean = panels[col]
            image = plots.action_heatmap(ax, grid, mean, minutes, title=title, colorbar=False)
            if col:
                ax.set_ylabel("")
    if image is not None:
        fig.colorbar(image, ax=axes, label=plots.ACTION_LABEL, shrink=0.9)
    return fig


def policy_figure(
    path: str | Path,
    actions: Mapping[str, np.ndarray],
    grid: HexGrid,
    minutes: float,
    blocks: int = 5,
) -> None:
    """The policy-evolution figure: one row per variant, the focal platform's discount ratio
    per interval (x, hours) and cell (y, by ring level), first in episode 1 alone, then its
    mean over each of ``blocks`` runs of consecutive episodes (e.g. 1-200, ..., 801-1000),
    one colour bar for all.

    Args:
        path: the PNG to write.
        actions: variant -> (episodes, T, n_cells) discount ratio (0-1), cells in
            ``grid.cells`` order; the rows follow the mapping's order.
        grid: the cells.
        minutes: length of an interval.
        blocks: runs of episodes after the first panel (fewer if fewer episodes).

    Raises:
        ValueError: an array is not (episodes, T, n_cells), or no variant has an episode.
    """
    plots.save_figure(draw_policy(actions, grid, minutes, blocks), path)


def _q_gain_tables(results: pd.DataFrame, variants: Sequence[str]) -> dict[str, pd.DataFrame]:
    """Per variant with any value, its ``q_refined - q_actor`` as an episode x seed table."""
    if "q_refined" not in results or "q_actor" not in results:
        return {}
    gains = results.assign(
        _q_gain=pd.to_numeric(results["q_refined"], errors="coerce")
        - pd.to_numeric(results["q_actor"], errors="coerce")
    )
    tables = {v: seed_table(gains, v, "_q_gain") for v in variants}
    return {v: t for v, t in tables.items() if _has_values(t)}


def draw_q_gain(results: pd.DataFrame, variants: Sequence[str]) -> Figure | None:
    """The figure of ``q_gain_figure``; None when no variant refines."""
    tables = _q_gain_tables(results, variants)
    if not tables:
        return None
    fig = plots.new_figure(8.5, 4.2)
    ax = fig.add_subplot()
    window = 1
    for variant, table in tables.items():
        colour = _colour(variants, variant)
        window = max(window, _draw_band(ax, table, colour=colour, label=variant))
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel(EPISODE_LABEL)
    _finish(ax, "q_refined - q_actor (fare units)", results)
    ax.set_title(
        "Critic value gained by the refiner over the actor's action, per episode"
        f"\n({_seeds_phrase(results)}{_smoothing_phrase(window)})",
        fontsize=10,
    )
    return fig


def q_gain_figure(path: str | Path, results: pd.DataFrame, variants: Sequence[str]) -> bool:
    """Per refining variant (pi-DDPG), ``q_refined - q_actor`` per training episode: the
    critic's value of the refined action over the actor's, mean over seeds with the 25-75%
    band and a line at 0. Variants without ``q_refined`` are left out; when none has it,
    nothing is drawn and no file is written.

    Returns:
        Whether the figure was drawn.
    """
    fig = draw_q_gain(results, variants)
    if fig is None:
        return False
    plots.save_figure(fig, path)
    return True


def draw_refiner_steps(gains: pd.DataFrame) -> Figure:
    """The figure of ``refiner_steps_figure``.

    Raises:
        ValueError: ``gains`` has no finite gain.
    """
    values = gains.assign(pct=100.0 * pd.to_numeric(gains["gain"], errors="coerce"))
    values = values[np.isfinite(values["pct"])]
    if values.empty:
        raise ValueError("no finite refiner gain to draw")
    episodes = sorted(values["episode"].unique())
    steps = sorted(values["steps"].unique())
    fig = plots.new_figure(max(8.0, 1.6 * len(episodes) + 2.0), 4.6)
    ax = fig.add_subplot()
    width = 0.8 / len(steps)
    for j, k in enumerate(steps):
        data = [values[(values["episode"] == e) & (values["steps"] == k)]["pct"] for e in episodes]
        positions = [i + (j - (len(steps) - 1) / 2) * width for i in range(len(episodes))]
        colour = f"C{j % 10}"
        ax.boxplot(
            data,
            positions=positions,
            widths=width * 0.85,
            showfliers=False,
            patch_artist=True,
            boxprops={"facecolor": colour, "alpha": 0.6, "edgecolor": colour},
            medianprops={"color": "black"},
            whiskerprops={"color": colour},
            capprops={"color": colour},
        )
        ax.plot([], [], color=colour, linewidth=6, alpha=0.6, label=f"K = {k}")
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xticks(range(len(episodes)), [str(e) for e in episodes])
    ax.set_xlabel("checkpoint: training episodes finished")
    ax.set_ylabel("Q gain per decision,\n(q_refined - q_actor) / |q_actor| (%)")
    ax.legend(fontsize=8, frameon=False)
    decisions = int(values.groupby(["episode", "steps"]).size().min())
    ax.set_title(
        "The refiner's gain in the critic's value, by training stage and refinement steps"
        f"\n({decisions} decisions per box, the same states and critic for every K;"
        "\nboxes 25-75%, whiskers 1.5 IQR, outliers not drawn)",
        fontsize=10,
    )
    return fig


def refiner_steps_figure(path: str | Path, gains: pd.DataFrame) -> None:
    """Boxplots of the percentage Q gain per decision (the paper's section 6.3 figure): one
    group per checkpoint, one box per K, from ``refiner_gain.csv``'s frame."""
    plots.save_figure(draw_refiner_steps(gains), path)
