"""``report.md`` of a run folder: a headline table and the figures that explain it.

``write_report(run_dir)`` reads ``config.yaml``, ``metrics.csv`` and ``traces.npz`` (written by
``marketsim.runner``) and writes ``report.md`` with PNG figures beside it. It can be re-run at
any time, also on a run that was interrupted (it reports the episodes that finished).
"""

from __future__ import annotations

import csv
import inspect
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib.ticker import MaxNLocator

from marketsim import plots
from marketsim.grid import HexGrid
from marketsim.runner import (
    CONFIG_FILE,
    METRIC_COLUMNS,
    METRICS_FILE,
    REPORT_FILE,
    TRACES_FILE,
)

REVENUE_PNG = "revenue.png"
MARKET_DAY_PNG = "market_day.png"
ACTION_HEATMAP_PNG = "focal_action_heatmap.png"
ACTION_MAP_PNG = "focal_action_map.png"
LEARNING_PNG = "learning.png"
FIGURES = (REVENUE_PNG, MARKET_DAY_PNG, ACTION_HEATMAP_PNG, ACTION_MAP_PNG, LEARNING_PNG)
REVENUE_UNIT = "fare units (a Standard trip to an adjacent cell pays 1)"


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of a run's ``metrics.csv``, numbers parsed; empty cells become None."""
    path = Path(run_dir) / METRICS_FILE
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _parse_cell(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def read_traces(run_dir: str | Path) -> dict[str, np.ndarray] | None:
    """The arrays of a run's ``traces.npz``, or None if it has none yet."""
    path = Path(run_dir) / TRACES_FILE
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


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
    rows = read_metrics(run_dir)
    traces = read_traces(run_dir)
    platforms = list(config["platforms"])
    focal = config["focal"]
    order = [focal] + [p for p in platforms if p != focal]
    episodes = sorted({int(r["episode"]) for r in rows})

    lines = [f"# Run report: {config['name']}", ""]
    lines += _scenario_summary(config, len(episodes))
    if not rows:
        lines += ["", "No episode finished, so there is nothing to report yet.", ""]
        return _write(run_dir, lines)

    lines += ["", "## Result", ""]
    lines += _headline(config, rows, order, len(episodes))

    lines += ["", "## Daily revenue over episodes", ""]
    _revenue_figure(run_dir / REVENUE_PNG, config, rows, order)
    lines += [
        f"![Daily revenue per platform and episode]({REVENUE_PNG})",
        "",
        "Each point is one day (episode); episode e faces the same order arrivals in every run",
        "with the same seed, whatever the policies, so runs compare episode by episode.",
    ]

    if traces is not None and int(traces["episodes"]) > 0:
        cells = [str(c) for c in traces["cells"]]
        grid = HexGrid.from_cells(cells, center=_centre(traces))
        # Per-cell arrays are in the run's cell order; follow the rebuilt grid's order.
        position = {c: k for k, c in enumerate(cells)}
        reorder = np.array([position[c] for c in grid.cells])
        n_ep = int(traces["episodes"])
        lines += ["", "## The market over the day", ""]
        _market_day_figure(run_dir / MARKET_DAY_PNG, traces, order)
        lines += [
            f"![Supply, demand and match rate over the day]({MARKET_DAY_PNG})",
            "",
            f"Means over {n_ep} episode(s), per 15-minute interval. Supply: online drivers per",
            "platform. Demand: orders per type in the interval (all cells), and those served.",
            "Match rate: matched idle drivers / idle drivers, pooled over episodes.",
        ]
        learns = bool(config["platforms"][focal].get("learn", False))
        actions = (traces["focal_action_last"] if learns else traces["focal_action"])[:, reorder]
        which = "in the last episode" if learns else f"mean over {n_ep} episode(s)"
        agent = _agent_label(config["platforms"][focal])
        lines += ["", f"## The focal platform's policy ({focal}: {agent})", ""]
        _action_heatmap_figure(
            run_dir / ACTION_HEATMAP_PNG,
            grid,
            actions,
            float(traces["interval_minutes"]),
            f"{focal} ({agent}): discount ratio per interval and cell\n({which})",
        )
        _action_map_figure(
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

    stats = _stat_columns(rows)
    if stats:
        lines += ["", "## Learning statistics", ""]
        _learning_figure(run_dir / LEARNING_PNG, rows, stats, order)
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
        "",
    ]
    return _write(run_dir, lines)


# --------------------------------------------------------------------------- text


def _scenario_summary(config: dict[str, Any], n_episodes: int) -> list[str]:
    market = config["market"]
    horizon = market.get("horizon")
    fares = market.get("fares") or {}
    fare_text = ", ".join(f"{k} {v}" for k, v in fares.items()) or "the profile's"
    profile = str(market["profile"])
    return [
        f"- Market: profile `{Path(profile).name if '/' in profile else profile}`, "
        f"{'the whole day' if horizon is None else f'{horizon} intervals of 15 minutes'}, "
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
        import agents

        signature = inspect.signature(agents.agent_class(kind).__init__).parameters
    except (ImportError, ValueError):  # an agent kind this install lacks: show everything
        return params
    shown = {}
    for name, value in params.items():
        default = signature[name].default if name in signature else inspect.Parameter.empty
        if isinstance(default, tuple):
            default = list(default)
        # A lone parameter is shown even at its default: "fixed_ratio(ratio=0.3)" says more.
        if value != default or len(params) == 1:
            shown[name] = value
    return shown


def _headline(
    config: dict[str, Any], rows: list[dict[str, Any]], order: list[str], n_episodes: int
) -> list[str]:
    focal = config["focal"]
    table = [
        "| platform | agent | mean daily revenue | ± std | match rate | share of matches |",
        "|---|---|---:|---:|---:|---:|",
    ]
    summary: dict[str, dict[str, float]] = {}
    for platform in order:
        mine = [r for r in rows if r["platform"] == platform]
        revenue = _values(mine, "revenue")
        summary[platform] = {
            "mean": _mean(revenue),
            "std": float(np.std(revenue, ddof=1)) if len(revenue) > 1 else math.nan,
            "match_rate": _mean(_values(mine, "match_rate")),
            "share": _mean(_values(mine, "share")),
        }
        s = summary[platform]
        name = f"**{platform}** (focal)" if platform == focal else platform
        agent = _agent_label(config["platforms"][platform])
        cells = [
            f"**{_num(s['mean'])}**" if platform == focal else _num(s["mean"]),
            _num(s["std"]),
            _pct(s["match_rate"]),
            _pct(s["share"]),
        ]
        table.append(f"| {name} | `{agent}` | " + " | ".join(cells) + " |")
    f = summary[focal]
    rank = 1 + sum(summary[p]["mean"] > f["mean"] for p in order if p != focal)
    sentence = (
        f"**{focal}** (`{_agent_label(config['platforms'][focal])}`) earns "
        f"**{_num(f['mean'])}** per day"
        + (f" (± {_num(f['std'])} std)" if not math.isnan(f["std"]) else "")
        + f" over {n_episodes} episode(s): rank {rank} of {len(order)} by revenue, "
        f"{_pct(f['share'])} of all matches, idle-driver match rate {_pct(f['match_rate'])}."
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
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def _num(value: float) -> str:
    if value is None or math.isnan(value):
        return "–"
    return f"{value:,.1f}" if abs(value) >= 10 else f"{value:.3g}"


def _pct(value: float) -> str:
    return "–" if value is None or math.isnan(value) else f"{100 * value:.1f}%"


def _values(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows if isinstance(r.get(key), int | float)]


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def _parse_cell(text: str | None) -> Any:
    if text is None or text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _stat_columns(rows: list[dict[str, Any]]) -> list[str]:
    """Numeric columns agents added beyond the documented ones."""
    seen: dict[str, None] = {}
    for row in rows:
        for key, value in row.items():
            if key not in METRIC_COLUMNS and isinstance(value, int | float):
                seen[key] = None
    return list(seen)


def _centre(traces: dict[str, np.ndarray]) -> str | None:
    rings = traces.get("ring")
    if rings is None:
        return None
    zero = np.flatnonzero(np.asarray(rings) == 0)
    return str(traces["cells"][zero[0]]) if zero.size else None


# --------------------------------------------------------------------------- figures


def _platform_styles(order: list[str]) -> dict[str, dict[str, Any]]:
    """One colour per platform; the focal one (first in ``order``) drawn thicker."""
    colours = [f"C{k}" for k in range(10)]
    styles = {}
    for k, platform in enumerate(sorted(order)):
        styles[platform] = {"color": colours[k % 10], "linewidth": 1.4, "label": platform}
    focal = order[0]
    styles[focal] = {**styles[focal], "linewidth": 2.8, "label": f"{focal} (focal)", "zorder": 3}
    return styles


def _revenue_figure(
    path: Path, config: dict[str, Any], rows: list[dict[str, Any]], order: list[str]
) -> None:
    fig = plots.new_figure(8.5, 4.8)
    ax = fig.add_subplot()
    styles = _platform_styles(order)
    for platform in order:
        mine = sorted((r for r in rows if r["platform"] == platform), key=lambda r: r["episode"])
        x = [int(r["episode"]) + 1 for r in mine]
        y = [float(r["revenue"]) for r in mine]
        style = dict(styles[platform])
        style["label"] = f"{style['label']}: {_agent_label(config['platforms'][platform])}"
        ax.plot(x, y, marker="o", markersize=4 if len(x) <= 60 else 0, **style)
    ax.set_xlabel("episode (day)")
    ax.set_ylabel("daily revenue (fare units)")
    ax.set_title("Daily revenue per platform")
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=8, loc="best")
    plots.save_figure(fig, path)


def _market_day_figure(path: Path, traces: dict[str, np.ndarray], order: list[str]) -> None:
    platforms = [str(p) for p in traces["platforms"]]
    index = {p: k for k, p in enumerate(platforms)}
    minutes = float(traces["interval_minutes"])
    steps = traces["online_drivers"].shape[0]
    hours = steps * minutes / 60.0
    x = (np.arange(steps) + 0.5) * minutes / 60.0  # interval midpoints
    styles = _platform_styles(order)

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


def _action_heatmap_figure(
    path: Path, grid: HexGrid, actions: np.ndarray, minutes: float, title: str
) -> None:
    fig = plots.new_figure(9.0, 5.5)
    ax = fig.add_subplot()
    plots.action_heatmap(ax, grid, actions, minutes, title=title)
    plots.save_figure(fig, path)


def _action_map_figure(path: Path, grid: HexGrid, values: np.ndarray, title: str) -> None:
    fig = plots.new_figure(7.0, 6.0)
    ax = fig.add_subplot()
    plots.hex_map(ax, grid, values, vmin=0.0, vmax=1.0, label=plots.ACTION_LABEL, title=title)
    plots.save_figure(fig, path)


def _learning_figure(
    path: Path, rows: list[dict[str, Any]], stats: list[str], order: list[str]
) -> None:
    styles = _platform_styles(order)
    fig = plots.new_figure(8.5, 2.6 * len(stats))
    axes = np.atleast_1d(fig.subplots(len(stats), 1, sharex=True, squeeze=False)[:, 0])
    for ax, stat in zip(axes, stats, strict=True):
        for p in order:
            mine = sorted(
                (r for r in rows if r["platform"] == p and isinstance(r.get(stat), int | float)),
                key=lambda r: r["episode"],
            )
            if mine:
                x = [int(r["episode"]) + 1 for r in mine]
                ax.plot(x, [float(r[stat]) for r in mine], marker="o", markersize=3, **styles[p])
        ax.set_ylabel(stat)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_title("Agent statistics per episode")
    axes[-1].set_xlabel("episode (day)")
    plots.save_figure(fig, path)
