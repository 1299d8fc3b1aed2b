"""The report over seeds of ``marketsim run --seeds`` (``DIR/report.md``, ``DIR/curves.png``):
each seed's greedy evaluation against always-accept, the mean over seeds with its 95% t
interval (seeds as the unit), the count of seeds above always-accept, and the training curve
over seeds (mean with a 25-75% band). ``tools/seed_table.py`` tabulates its runs with it too.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marketsim.files import write_text_atomic
from marketsim.lab.evaluation import BASELINE, read_evaluation, summarize
from marketsim.lab.rundir import (
    CONFIG_FILE,
    REFERENCE_COLUMN,
    platform_metrics,
    read_metrics,
    read_seeds,
    seed_dir,
)
from marketsim.lab.scenario import load_scenario
from marketsim.lab.stats import t_quantile

REPORT_FILE = "report.md"
CURVES_FILE = "curves.png"


def mean_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """The mean and its 95% t interval (NaN bounds for fewer than two values)."""
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, math.nan, math.nan
    half = t_quantile(0.975, len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return mean, mean - half, mean + half


def seed_row(run_dir: Path, seed: int) -> dict[str, Any]:
    """A seed's greedy evaluation: the trained policy and threshold against always-accept in
    the first learning seat (``evaluation.csv``)."""
    evaluation = read_evaluation(run_dir)
    seat = evaluation["seat"].iloc[0]
    by_policy = {s.policy: s for s in summarize(evaluation) if s.seat == seat}
    base = by_policy[BASELINE]
    mine = evaluation[(evaluation["seat"] == seat) & (evaluation["policy"] == BASELINE)]
    base_days = mine.sort_values("day", kind="stable")
    row: dict[str, Any] = {
        "seed": seed,
        "seat": seat,
        "days": base.days,
        "always_accept": base.mean_revenue,
        "env_seeds": [int(v) for v in base_days["env_seed"]],
        "always_accept_days": [float(v) for v in base_days["revenue"]],
        "refiner_positive": refiner_positive(run_dir, seat),
    }
    for label in ("trained", "threshold"):
        vs = by_policy[label].vs_baseline
        row[label] = {
            "gain": vs.mean,
            "pct": 100 * vs.mean / base.mean_revenue,
            "low_pct": 100 * vs.low / base.mean_revenue,
            "high_pct": 100 * vs.high / base.mean_revenue,
            "wins": vs.wins,
            "match_rate": by_policy[label].match_rate,
        }
    return row


def refiner_positive(run_dir: Path, seat: str) -> float | None:
    """Share of training episodes whose mean refined Q beat the actor's (pi-DDPG's
    ``q_refined > q_actor`` in ``metrics.csv``); None for a learner without a refiner."""
    mine = platform_metrics(read_metrics(run_dir), seat)
    if "q_refined" not in mine or "q_actor" not in mine:
        return None
    mine = mine[mine["q_refined"].notna() & mine["q_actor"].notna()]
    if mine.empty:
        return None
    return int((mine["q_refined"] > mine["q_actor"]).sum()) / len(mine)


def seeds_table(rows: list[dict[str, Any]], title: str) -> tuple[str, dict[str, Any]]:
    """A Markdown table of ``seed_row``s (with a ``reference`` column where every row has
    one) and the summary over seeds: mean gain, its 95% interval, seeds above always-accept."""
    has_ref = all("reference" in r for r in rows)
    head = (
        "| seed | trained vs always_accept | 95% CI | days won | match rate | threshold "
        "| refiner gain > 0 |"
    )
    rule = "|---:|---:|---|---:|---:|---:|---:|"
    if has_ref:
        head += " per-cell reference | trained - reference |"
        rule += "---:|---:|"
    lines = [f"### {title}", "", head, rule]
    for r in rows:
        t = r["trained"]
        share = r["refiner_positive"]
        refiner = "-" if share is None else f"{100 * share:.0f}%"
        interval = (
            f"[{t['low_pct']:+.2f}%, {t['high_pct']:+.2f}%]"
            if math.isfinite(t["low_pct"])
            else "- (one day)"
        )
        line = (
            f"| {r['seed']} | {t['gain']:+.1f} ({t['pct']:+.2f}%) | "
            f"{interval} | {t['wins']}/{r['days']} | "
            f"{100 * t['match_rate']:.1f}% | {r['threshold']['pct']:+.2f}% | "
            f"{refiner} |"
        )
        if has_ref:
            gap = t["pct"] - r["reference"]["pct"]
            line += f" {r['reference']['pct']:+.2f}% | {gap:+.2f} points |"
        lines.append(line)
    summary: dict[str, Any] = {}
    for label in ("trained", "threshold", *(["reference"] if has_ref else [])):
        mean, lo, hi = mean_interval([r[label]["pct"] for r in rows])
        summary[label] = {
            "mean_pct": mean,
            "low_pct": lo,
            "high_pct": hi,
            "seeds_above": sum(r[label]["gain"] > 0 for r in rows),
        }
    s = summary["trained"]
    interval = (
        f"95% CI {s['low_pct']:+.2f}% to {s['high_pct']:+.2f}%"
        if len(rows) > 1
        else "one seed: no interval"
    )
    lines += [
        "",
        f"Over {len(rows)} seed(s): trained **{s['mean_pct']:+.2f}%** ({interval}), above "
        f"always-accept on **{s['seeds_above']} of {len(rows)}** seeds; threshold "
        f"{summary['threshold']['mean_pct']:+.2f}%"
        + (
            f"; per-cell reference {summary['reference']['mean_pct']:+.2f}% on the same days "
            f"(trained - reference: {s['mean_pct'] - summary['reference']['mean_pct']:+.2f} "
            "points)."
            if has_ref
            else "."
        ),
    ]
    return "\n".join(lines) + "\n", summary


def learning_curves(out_dir: str | Path) -> dict[str, np.ndarray] | None:
    """Per seed and episode, the focal learner's gain over always-accept on the same day, in
    percent: ``{"episodes": (E,), "gain": (seeds, E)}`` over the episodes every seed has
    finished; None without a learning focal platform."""
    out = Path(out_dir)
    curves = []
    for seed in read_seeds(out):
        run = seed_dir(out, seed)
        config = load_scenario(run / CONFIG_FILE)
        if not config.platforms[config.focal].learn:
            return None
        mine = platform_metrics(read_metrics(run), config.focal)
        revenue = mine["revenue"].to_numpy(dtype=float)
        curves.append(100 * (revenue / mine[REFERENCE_COLUMN].to_numpy(dtype=float) - 1))
    length = min(len(c) for c in curves)
    if length == 0:
        return None
    return {
        "episodes": np.arange(1, length + 1),
        "gain": np.array([c[:length] for c in curves]),
    }


def write_seeds_report(out_dir: str | Path) -> Path:
    """Write the seeds folder's ``report.md`` (and ``curves.png``).

    Returns:
        The path of ``report.md``.
    """
    out = Path(out_dir)
    seeds = read_seeds(out)
    first = load_scenario(seed_dir(out, seeds[0]) / CONFIG_FILE)
    lines = [f"# Runs over {len(seeds)} seeds: {first.name}", ""]
    lines += [
        f"Seeds {', '.join(map(str, seeds))}; each seed's run folder is `seed-<k>/`, with its "
        "own report. The learners of all seeds trained as one batched population per "
        "learning platform.",
        "",
    ]
    evaluated = [s for s in seeds if not read_evaluation(seed_dir(out, s)).empty]
    if evaluated:
        rows = [seed_row(seed_dir(out, s), s) for s in evaluated]
        title = f"Greedy evaluation of {rows[0]['seat']} against always-accept"
        text, _ = seeds_table(rows, title)
        lines += [text]
        if len(evaluated) < len(seeds):
            missing = ", ".join(str(s) for s in seeds if s not in evaluated)
            lines += [f"Not evaluated yet: seed(s) {missing}.", ""]
    curves = learning_curves(out)
    if curves is not None:
        _plot_curves(curves, out / CURVES_FILE, first.focal)
        gain = curves["gain"]
        last = gain[:, -max(1, gain.shape[1] // 10) :].mean(axis=1)
        mean, lo, hi = mean_interval(list(last))
        lines += [
            "## Learning curves",
            "",
            f"![{first.focal}'s gain over always-accept on each training day]({CURVES_FILE})",
            "",
            f"Training days (with exploration) of {first.focal} against always-accept on the "
            "same day: the mean over seeds with the 25-75% band. Over the last tenth of "
            f"training ({gain.shape[1] - gain.shape[1] * 9 // 10} day(s)): "
            f"{mean:+.2f}% on average"
            + (f" (95% CI {lo:+.2f}% to {hi:+.2f}% over seeds)" if len(last) > 1 else "")
            + ".",
            "",
        ]
    write_text_atomic(out / REPORT_FILE, "\n".join(lines))
    return out / REPORT_FILE


def _plot_curves(curves: dict[str, np.ndarray], path: Path, focal: str) -> None:
    from marketsim.plots import new_figure, save_figure  # matplotlib: only to draw

    episodes, gain = curves["episodes"], curves["gain"]
    fig = new_figure(8.0, 4.5)
    ax = fig.subplots()
    low, high = np.percentile(gain, [25, 75], axis=0)
    ax.fill_between(episodes, low, high, alpha=0.3, label="25-75% of seeds")
    ax.plot(episodes, gain.mean(axis=0), label=f"mean over {len(gain)} seeds")
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("training episode (day)")
    ax.set_ylabel(f"{focal}: revenue vs always-accept (%)")
    ax.legend()
    save_figure(fig, path)
