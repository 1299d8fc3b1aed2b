"""The first screen of a run's ``report.md`` for learners: the greedy evaluation's verdict.

``evaluation_section(run_dir, evaluation, n_episodes)`` turns ``evaluation.csv`` (read by
``evaluation.read_evaluation``, summarised by ``evaluation.summarize``) into a sentence per
seat, how the trained policy compares with always_accept on the same fresh days (mean daily
revenue, paired difference with its 95% t interval, days won), and the table of every policy
evaluated; ``marketsim.lab.reports.run`` puts it under the headline.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from marketsim.lab.evaluation import BASELINE, summarize
from marketsim.lab.reports import formatting as fmt

REVENUE_UNIT = "fare units (a Standard trip to an adjacent cell pays 1)"


def evaluation_section(run_dir: Path, evaluation: pd.DataFrame, n_episodes: int) -> list[str]:
    """First-screen text: the trained policy against always_accept in greedy evaluation."""
    if evaluation.empty:
        return [
            "Not evaluated yet: `marketsim evaluate "
            f"{run_dir}` plays the trained policies greedily against always_accept, "
            "fixed_ratio 0.3 and threshold in their seats.",
        ]
    summaries = summarize(evaluation)
    days = summaries[0].days
    trained = int(evaluation["checkpoint_episodes"].iloc[0])
    lines = []
    for seat in dict.fromkeys(s.seat for s in summaries):
        mine = [s for s in summaries if s.seat == seat]
        own = mine[0]  # the seat's own policy is evaluated first
        base = next((s for s in mine if s.policy == BASELINE), None)
        vs = own.vs_baseline
        if base is None or vs is None:
            continue
        if vs.low > 0:
            verdict = "above always_accept (the interval excludes 0)"
        elif vs.high < 0:
            verdict = "below always_accept (the interval excludes 0)"
        else:
            verdict = "no clear difference (the interval includes 0)"
        lines.append(
            f"**{seat}**'s {own.policy} `{own.agent}` policy earns "
            f"**{fmt.num(own.mean_revenue)}** per day in greedy evaluation on {days} fresh days, "
            f"vs **{fmt.num(base.mean_revenue)}** for always_accept in the same seat on the same "
            f"days: {fmt.signed(vs.mean)} ({fmt.signed(100 * vs.mean / base.mean_revenue, '%')}), "
            f"95% CI {interval(vs.low, vs.high)}, higher on {vs.wins} of {vs.n} days: "
            f"{verdict}."
        )
        lines.append("")
    lines += [
        "| seat | policy | agent | mean daily revenue | ± std | vs always_accept | 95% CI | "
        "days won | match rate |",
        "|---|---|---|---:|---:|---:|---|---:|---:|",
    ]
    for s in summaries:
        vs = s.vs_baseline
        cells = [
            s.seat,
            f"**{s.policy}**" if s.policy in ("trained", "scenario") else s.policy,
            f"`{s.agent}`",
            fmt.num(s.mean_revenue),
            fmt.num(s.std_revenue),
            "(baseline)" if vs is None else fmt.signed(vs.mean),
            "" if vs is None else interval(vs.low, vs.high),
            "" if vs is None else f"{vs.wins}/{vs.n}",
            fmt.pct(s.match_rate),
        ]
        table_row = "| " + " | ".join(cells) + " |"
        lines.append(table_row)
    stale = (
        f" (the run now has {n_episodes} episodes: `marketsim evaluate {run_dir}` re-evaluates)"
        if trained != n_episodes
        else ""
    )
    lines += [
        "",
        f"Policies of the checkpoint after {trained} training episode(s){stale}, acting without",
        "exploration noise, each in the seat while the other platforms keep their own policies.",
        "Every policy plays the same evaluation days (seeds disjoint from the training days), so",
        "the market's orders are identical and `vs always_accept` is the mean of the paired daily",
        "differences; the interval is mean ± t(0.975, n-1) · sd / √n over the days.",
        f"Days won: days the policy earned more than always_accept. Revenue in {REVENUE_UNIT}.",
    ]
    return lines


def interval(low: float, high: float) -> str:
    """A 95% interval as ``[low, high]``, signed; a dash for one day (no interval)."""
    if math.isnan(low) or math.isnan(high):
        return "– (one day)"
    return f"[{fmt.signed(low)}, {fmt.signed(high)}]"
