"""The figures of an experiment: variants of one scenario, each trained on the same seeds.

``marketsim experiment`` gathers one row per (variant, seed, training episode) of the focal
platform into the ``results`` frame (columns ``variant``, ``seed``, ``episode`` (0-based),
``revenue``, ``always_accept_revenue``, ``gain_pct``, ``revenue_standard``,
``revenue_discount``, ``matched_1`` to ``matched_3``, ``match_rate``, ``q_actor``,
``q_refined``). Seeds are the same for every variant, so episode e of seed s is the same
market day for every variant: ``bands.paired_improvement`` compares two variants day by day.

Curves are the mean over seeds with the 25-75% band of the seeds (no band with one seed), the
episode on the x axis counted from 1. A run longer than ``bands.LONG_RUN`` episodes is
smoothed: each seed's series gets the trailing moving average of ``stats.smoothing_window``
episodes before the mean and the band are taken (so the band is the spread of the seeds'
moving averages), and the raw mean is drawn faintly behind. Episodes a seed lacks and NaN
values are skipped: every statistic is over the values present (``marketsim.lab.experiment.
bands`` holds those tables and the band drawing).

Each ``draw_*`` returns a ``Figure`` (the tests check the figures without rendering them);
``FIGURES`` names them with their file and the data each is drawn from, and ``write`` draws
one into an experiment folder. ``draw_refiner_steps`` draws the other table,
``refiner_gain.csv`` (``marketsim.lab.refiner_gains``): the refiner's gain per decision as
boxplots, by checkpoint and K.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from marketsim import plots
from marketsim.core.grid import HexGrid
from marketsim.lab.experiment import bands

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
    """Per variant, ``column`` per training episode: the mean over seeds with the 25-75% band.

    For ``revenue`` the always-accept level (what always-accept earns in the seat on the same
    days: the mean over seeds and variants, smoothed like the curves) is drawn dashed in black,
    unless no variant has it. Variants whose ``column`` is all NaN are left out.
    """
    fig = plots.new_figure(8.5, 4.8)
    ax = fig.add_subplot()
    window = 1
    drawn = 0
    for variant in variants:
        table = bands.seed_table(results, variant, column)
        if not bands.has_values(table):
            continue
        colour = bands.variant_colour(variants, variant)
        window = max(window, bands.draw_band(ax, table, colour=colour, label=variant))
        drawn += 1
    if column == "revenue":
        reference = (
            results.groupby(["episode", "seed"])["always_accept_revenue"].mean().unstack("seed")
            if "always_accept_revenue" in results
            else pd.DataFrame()
        )
        if len(reference) and bands.has_values(reference):
            x, mean, *_ = bands.summary(reference.astype(np.float64), band=False)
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
        bands.note(ax, f"no variant has {column}")
    ax.set_xlabel(EPISODE_LABEL)
    bands.finish(ax, ylabel or LABELS.get(column, column), results)
    ax.set_title(
        (title or f"Focal platform: {column} per training episode")
        + f"\n({bands.seeds_phrase(results)}{bands.smoothing_phrase(window)})",
        fontsize=10,
    )
    return fig


def draw_gain(results: pd.DataFrame, variants: Sequence[str]) -> Figure:
    """Per variant, the percent gain over always-accept on the same day (``gain_pct``) per
    episode: mean over seeds with the 25-75% band and a line at 0; variants with no learner
    (gain all NaN) are left out."""
    return draw_curves(
        results,
        variants,
        column="gain_pct",
        ylabel=LABELS["gain_pct"],
        title="Focal platform: revenue gain over always-accept on the same day",
        zero_line=True,
    )


def draw_improvement(results: pd.DataFrame, pairs: Sequence[tuple[str, str]]) -> Figure:
    """For each pair (a, b), the per-episode improvement of a over b in percent (the paper's
    per-episode improvement of pi-DDPG over DDPG): ``100 * (revenue_a / revenue_b - 1)`` on
    each (seed, episode), then its mean over seeds with the 25-75% band, and a line at 0. One
    panel per pair, stacked, titled "a over b".

    Raises:
        ValueError: ``pairs`` is empty.
    """
    if not pairs:
        raise ValueError("improvement figure: no pairs of variants to compare")
    fig = plots.new_figure(8.5, 3.4 * len(pairs))
    axes = fig.subplots(len(pairs), 1, sharex=True, squeeze=False)[:, 0]
    variants = list(dict.fromkeys(results["variant"]))
    for ax, (a, b) in zip(axes, pairs, strict=True):
        table = bands.paired_improvement(results, a, b)
        colour = bands.variant_colour(variants, a) if a in variants else "C0"
        if bands.has_values(table):
            window = bands.draw_band(ax, table, colour=colour, label=f"{a} / {b} - 1")
            subtitle = f"{bands.seeds_phrase(results)}{bands.smoothing_phrase(window)}"
        else:
            bands.note(ax, "no (seed, episode) with the revenue of both")
            subtitle = "nothing to compare"
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_title(f"{a} over {b}\n(per day on the same days, {subtitle})", fontsize=10)
        bands.finish(ax, "revenue improvement (%)", results, legend=False)
    axes[-1].set_xlabel(EPISODE_LABEL)
    return fig


OPERATIONS: tuple[tuple[str, str, str], ...] = (
    ("revenue_standard", "Standard revenue", LABELS["revenue_standard"]),
    ("revenue_discount", "Discount revenue", LABELS["revenue_discount"]),
    ("matched_1", f"Matched orders, {plots.ORDER_TYPE_LABELS[0]}", "matched orders per day"),
    ("matched_2", f"Matched orders, {plots.ORDER_TYPE_LABELS[1]}", "matched orders per day"),
    ("matched_3", f"Matched orders, {plots.ORDER_TYPE_LABELS[2]}", "matched orders per day"),
    ("match_rate", "Idle-driver match rate", "matched idle / idle drivers"),
)


def draw_operations(results: pd.DataFrame, variants: Sequence[str]) -> Figure:
    """How each variant earns, per training episode (mean over seeds, no band): Standard and
    Discount revenue, matched orders of each type (1 = Discount only, 2 = Standard only,
    3 = either; one panel each) and the idle-driver match rate (0-1); six panels sharing the
    episode axis, smoothed for long runs like ``draw_curves``."""
    fig = plots.new_figure(11.0, 9.0)
    axes = fig.subplots(3, 2, sharex=True).reshape(-1)
    window = 1
    for ax, (column, title, ylabel) in zip(axes, OPERATIONS, strict=True):
        drawn = 0
        for variant in variants:
            table = bands.seed_table(results, variant, column)
            if not bands.has_values(table):
                continue
            colour = bands.variant_colour(variants, variant)
            window = max(
                window, bands.draw_band(ax, table, colour=colour, label=variant, band=False)
            )
            drawn += 1
        if not drawn:
            bands.note(ax, f"no {column}")
        if column == "match_rate":
            ax.set_ylim(0.0, 1.02)
        ax.set_title(title, fontsize=10)
        bands.finish(ax, ylabel, results, legend=False)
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
        f"({bands.seeds_phrase(results, band=False)}{bands.smoothing_phrase(window)})",
        fontsize=11,
    )
    return fig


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
    arrays = {}
    for variant, values in actions.items():
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 3 or values.shape[2] != grid.n_cells:
            raise ValueError(
                f"policy figure: {variant}'s actions must be (episodes, T, {grid.n_cells}), "
                f"got {values.shape}"
            )
        if values.shape[0]:
            arrays[variant] = values
    if not arrays:
        raise ValueError("policy figure: no variant has an episode of actions")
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


def _q_gain_tables(results: pd.DataFrame, variants: Sequence[str]) -> dict[str, pd.DataFrame]:
    """Per variant with any value, its ``q_refined - q_actor`` as an episode x seed table."""
    if "q_refined" not in results or "q_actor" not in results:
        return {}
    gains = results.assign(
        _q_gain=pd.to_numeric(results["q_refined"], errors="coerce")
        - pd.to_numeric(results["q_actor"], errors="coerce")
    )
    tables = {v: bands.seed_table(gains, v, "_q_gain") for v in variants}
    return {v: t for v, t in tables.items() if bands.has_values(t)}


def draw_q_gain(results: pd.DataFrame, variants: Sequence[str]) -> Figure | None:
    """Per refining variant (pi-DDPG), ``q_refined - q_actor`` per training episode: the
    critic's value of the refined action over the actor's, mean over seeds with the 25-75%
    band and a line at 0. Variants without ``q_refined`` are left out; when none has it,
    nothing is drawn and no file is written.

    Returns:
        Whether the figure was drawn.
    """
    tables = _q_gain_tables(results, variants)
    if not tables:
        return None
    fig = plots.new_figure(8.5, 4.2)
    ax = fig.add_subplot()
    window = 1
    for variant, table in tables.items():
        colour = bands.variant_colour(variants, variant)
        window = max(window, bands.draw_band(ax, table, colour=colour, label=variant))
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel(EPISODE_LABEL)
    bands.finish(ax, "q_refined - q_actor (fare units)", results)
    ax.set_title(
        "Critic value gained by the refiner over the actor's action, per episode"
        f"\n({bands.seeds_phrase(results)}{bands.smoothing_phrase(window)})",
        fontsize=10,
    )
    return fig


def draw_refiner_steps(gains: pd.DataFrame) -> Figure:
    """Boxplots of the percentage Q gain per decision (the paper's section 6.3 figure): one
    group per checkpoint, one box per K, from ``refiner_gain.csv``'s frame.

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


# --------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class FigureKind:
    """One experiment figure: the file it is written to, the data it is drawn from (the
    names of ``draw``'s positional arguments, in order) and the function drawing it (None:
    nothing to draw)."""

    file: str
    needs: tuple[str, ...]
    draw: Callable[..., Figure | None]


FIGURES: dict[str, FigureKind] = {
    "curves": FigureKind("curves.png", ("results", "variants"), draw_curves),
    "gain": FigureKind("gain.png", ("results", "variants"), draw_gain),
    "improvement": FigureKind("improvement.png", ("results", "pairs"), draw_improvement),
    "operations": FigureKind("operations.png", ("results", "variants"), draw_operations),
    "q_gain": FigureKind("q_gain.png", ("results", "variants"), draw_q_gain),
    "refiner_steps": FigureKind("refiner_steps.png", ("gains",), draw_refiner_steps),
    "policy": FigureKind("policy.png", ("actions", "grid", "minutes"), draw_policy),
}


def write(name: str, folder: str | Path, data: Mapping[str, object], **options: object) -> bool:
    """Draw the figure ``name`` of ``FIGURES`` from ``data`` into its file in ``folder``.

    Args:
        name: a key of ``FIGURES``.
        folder: where the PNG goes (under the figure's ``file`` name).
        data: at least the figure's ``needs`` (``results``, ``variants``, ``pairs``,
            ``actions``, ``grid``, ``minutes``, ``gains``); other keys are ignored.
        **options: keyword arguments of the figure's ``draw`` (e.g. ``column`` of curves).

    Returns:
        Whether the figure was drawn; when its ``draw`` has nothing to draw (``q_gain`` with
        no refining variant) no file is written.

    Raises:
        ValueError: what the figure's ``draw`` raises on data it cannot draw.
    """
    kind = FIGURES[name]
    fig = kind.draw(*(data[need] for need in kind.needs), **options)
    if fig is None:
        return False
    plots.save_figure(fig, Path(folder) / kind.file)
    return True
