"""Figures of the market: hex maps of per-cell values, policy heatmaps, daily curves.

Everything draws on ``matplotlib.figure.Figure`` objects with the Agg canvas, never through
``pyplot``: no window opens, no global figure state is shared between callers (a run's report
and an env's ``render("rgb_array")`` may draw at the same time), and figures are freed when
they go out of scope.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h3
import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from marketsim.core.grid import HexGrid
from marketsim.files import write_atomic

ACTION_CMAP = "viridis"  # the paper's policy figures: yellow = ratio near 1, purple = near 0
ACTION_LABEL = "discount ratio (share of idle drivers with the option on)"
ORDER_TYPE_LABELS = ("type 1: Discount only", "type 2: Standard only", "type 3: either")
DPI = 110


def new_figure(width: float = 8.0, height: float = 5.0) -> Figure:
    """A figure on the Agg canvas (inches)."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG (atomically: a reader never sees half a file)."""
    return write_atomic(Path(path), lambda fh: fig.savefig(fh, format="png", dpi=DPI))


def hex_map(
    ax: Axes,
    grid: HexGrid,
    values: Sequence[float] | np.ndarray,
    cmap: str = ACTION_CMAP,
    vmin: float | None = None,
    vmax: float | None = None,
    label: str | None = None,
    *,
    annotate: bool | None = None,
    fmt: str = "{:.2f}",
    title: str | None = None,
    ink: str = "shade",
) -> PolyCollection:
    """Draw each H3 cell of ``grid`` as its polygon, coloured by its value.

    Args:
        ax: the axes to draw on (x = longitude, y = latitude, aspect corrected for latitude).
        grid: the cells.
        values: (n_cells,) one value per cell in action order; NaN cells are drawn grey.
        cmap: colormap name.
        vmin: bottom of the colour scale (default: the smallest value).
        vmax: top of the colour scale (default: the largest value).
        label: colour bar label (with units); None draws no colour bar.
        annotate: write each value in its cell; default: when there are at most 61 cells.
        fmt: format of the annotations.
        title: axes title.
        ink: how an annotation's colour is chosen: ``"shade"``, black above 60% of the colour
            scale (for ``viridis``, light at the top); ``"luminance"``, black on a light fill
            (for any colormap, e.g. a diverging one light in the middle).

    Returns:
        The polygons' collection (for a colour bar of the caller's own).
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.shape != (grid.n_cells,):
        raise ValueError(f"hex_map: need {grid.n_cells} values, got {values.shape}")
    # h3 gives (lat, lng) vertices; matplotlib wants (x, y) = (lng, lat).
    polygons = [np.array(h3.cell_to_boundary(c))[:, ::-1] for c in grid.cells]
    colormap = colormaps[cmap].with_extremes(bad="lightgrey")
    collection = PolyCollection(
        polygons, cmap=colormap, edgecolors="white", linewidths=0.8, zorder=1
    )
    collection.set_array(np.ma.masked_invalid(values))
    finite = values[np.isfinite(values)]
    lo = vmin if vmin is not None else (float(finite.min()) if finite.size else 0.0)
    hi = vmax if vmax is not None else (float(finite.max()) if finite.size else 1.0)
    collection.set_clim(lo, hi if hi > lo else lo + 1e-9)
    ax.add_collection(collection)
    ax.autoscale_view()

    centres = grid.latlng()
    # One degree of longitude is cos(latitude) degrees of latitude long: keep hexagons regular.
    ax.set_aspect(1.0 / np.cos(np.radians(centres[:, 0].mean())))
    ax.set_xlabel("longitude (°E)")
    ax.set_ylabel("latitude (°N)")
    ax.xaxis.set_major_locator(MaxNLocator(4))  # degrees with 2 decimals overlap otherwise
    ax.yaxis.set_major_locator(MaxNLocator(5))
    if title:
        ax.set_title(title)
    if annotate is None:
        annotate = grid.n_cells <= 61
    if ink not in ("shade", "luminance"):
        raise ValueError(f"hex_map: ink must be 'shade' or 'luminance', got {ink!r}")
    if annotate:
        fills = collection.to_rgba(values)
        for (lat, lng), value, fill in zip(centres, values, fills, strict=True):
            if not np.isfinite(value):
                continue
            if ink == "shade":
                light = collection.norm(value) > 0.6
            else:  # ITU-R BT.601 luma of the fill
                light = 0.299 * fill[0] + 0.587 * fill[1] + 0.114 * fill[2] > 0.5
            colour = "black" if light else "white"
            ax.text(lng, lat, fmt.format(value), ha="center", va="center", fontsize=7, color=colour)
    if label is not None:
        ax.figure.colorbar(collection, ax=ax, label=label, shrink=0.85)
    return collection


def render_rgb(
    grid: HexGrid,
    values: Sequence[float] | np.ndarray,
    *,
    cmap: str = ACTION_CMAP,
    vmin: float | None = 0.0,
    vmax: float | None = 1.0,
    label: str | None = None,
    title: str | None = None,
    size: tuple[int, int] = (480, 480),
) -> np.ndarray:
    """A hex map as an RGB image, for ``MarketEnv.render("rgb_array")``.

    Args:
        grid: the cells.
        values: (n_cells,) one value per cell in action order.
        cmap: colormap name.
        vmin: bottom of the colour scale (None: the smallest value).
        vmax: top of the colour scale (None: the largest value).
        label: colour bar label; None draws none.
        title: image title (e.g. the interval's clock time).
        size: (width, height) in pixels.

    Returns:
        (height, width, 3) uint8 array.
    """
    width, height = size
    fig = Figure(figsize=(width / 100, height / 100), dpi=100, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    hex_map(ax, grid, values, cmap=cmap, vmin=vmin, vmax=vmax, label=label, title=title)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def hour_ticks(ax: Axes, hours: float) -> None:
    """Label the x axis in hours of the day, 0 to ``hours``."""
    step = 3 if hours > 8 else 1
    ax.set_xlim(0, hours)
    ax.set_xticks(np.arange(0, hours + 1e-9, step))
    ax.set_xlabel("hour of day")


def action_heatmap(
    ax: Axes,
    grid: HexGrid,
    actions: np.ndarray,
    interval_minutes: float = 15,
    *,
    title: str | None = None,
    colorbar: bool = True,
) -> Any:
    """The paper's policy-evolution figure: action per interval (x, hours) and cell (y).

    Cells run bottom to top in action order, which is by ring level (the centre at the bottom);
    white lines mark where a ring ends.

    Args:
        ax: the axes.
        grid: the cells.
        actions: (T, n_cells) discount ratio per interval and cell.
        interval_minutes: length of an interval.
        title: axes title.
        colorbar: draw a colour bar beside the axes (off for panels sharing one).

    Returns:
        The image (for a colour bar of the caller's own).
    """
    actions = np.asarray(actions, dtype=np.float64)
    steps = actions.shape[0]
    hours = steps * interval_minutes / 60.0
    image = ax.imshow(
        actions.T,
        origin="lower",
        aspect="auto",
        cmap=ACTION_CMAP,
        vmin=0.0,
        vmax=1.0,
        extent=(0.0, hours, 0.0, grid.n_cells),
        interpolation="nearest",
    )
    rings = np.asarray(grid.ring)
    ends = np.flatnonzero(np.diff(rings)) + 1  # first index of each new ring
    for end in ends:
        ax.axhline(end, color="white", linewidth=1.2)
    starts = np.concatenate([[0], ends])
    stops = np.concatenate([ends, [grid.n_cells]])
    ax.set_yticks((starts + stops) / 2.0)
    ax.set_yticklabels([f"ring {int(rings[s])}" for s in starts])
    ax.set_ylabel("cells by ring level (centre at bottom)")
    hour_ticks(ax, hours)
    if title:
        ax.set_title(title)
    if colorbar:
        ax.figure.colorbar(image, ax=ax, label=ACTION_LABEL)
    return image
