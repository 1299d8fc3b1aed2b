"""Learners side by side on the same seeds and days: the tables of docs/training.md's yardstick.

Reads the per-budget tables ``tools/seed_table.py --budgets`` writes (``DIR/table-ep-<E>.json``)
for several learners trained on the same seeds, and prints one Markdown table per budget: per
seed each learner's greedy gain over always-accept with its 95% interval over the seed's
evaluation days, then the mean over the seeds with its t interval (seeds as the unit) and the
seeds above always-accept and above the ``threshold`` rule; and each learner's gap to the
first one (``--against``, default the first column), paired by seed. Every seed's
always-accept days must be the same in every folder (the same evaluation days), else the
columns would not pair and the tool stops.

    .venv/bin/python tools/yardstick.py --budgets 20,100 \\
        cell_bandit=docs/yardstick/cell_bandit-0-4 pi_ddpg=docs/yardstick/pi_ddpg-0-4

A column may join several folders (``NAME=DIR1,DIR2``: seeds run apart). A column without a
budget's table in each of its folders is left out of that budget's table (which says so).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from marketsim.lab.stats import t_quantile  # noqa: E402
from marketsim.schema import parse_seeds  # noqa: E402


def read_budget(folders: Sequence[Path], budget: int) -> dict[int, dict[str, Any]] | None:
    """The rows by seed of the folders' tables after ``budget`` days (one learner's seeds,
    run in several folders), or None if one of them has no such table."""
    rows: dict[int, dict[str, Any]] = {}
    for folder in folders:
        path = folder / f"table-ep-{budget:06d}.json"
        if not path.is_file():
            return None
        rows.update({int(row["seed"]): row for row in json.loads(path.read_text())["rows"]})
    return rows


def cell(low: float, mid: float, high: float) -> str:
    return f"{mid:+.2f}% [{low:+.2f}, {high:+.2f}]"


def summary(values: list[float]) -> tuple[float, float, float]:
    """(low, mean, high) of the t interval over seeds (mean only for one seed)."""
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, mean, mean
    half = t_quantile(0.975, len(values) - 1) * statistics.stdev(values) / len(values) ** 0.5
    return mean - half, mean, mean + half


def budget_table(columns: dict[str, dict[int, dict[str, Any]]], against: str) -> str:
    """One budget's Markdown table (module docstring)."""
    names = list(columns)
    seeds = sorted(set.intersection(*(set(rows) for rows in columns.values())))
    if not seeds:
        raise SystemExit("no seed is in every folder")
    first = columns[names[0]]
    for name in names[1:]:
        for seed in seeds:
            a, b = first[seed]["always_accept_days"], columns[name][seed]["always_accept_days"]
            if max(abs(x - y) for x, y in zip(a, b, strict=True)) > 1e-6:
                raise SystemExit(f"seed {seed}: {name}'s evaluation days are not {names[0]}'s")
    head = "| seed | " + " | ".join(f"`{n}`" for n in names) + " | `threshold` |"
    lines = [head, "|---:|" + "---:|" * (len(names) + 1)]
    for seed in seeds:
        cells = [
            cell(r["low_pct"], r["pct"], r["high_pct"])
            for r in (columns[n][seed]["trained"] for n in names)
        ]
        threshold = first[seed]["threshold"]["pct"]
        lines.append(f"| {seed} | " + " | ".join(cells) + f" | {threshold:+.2f}% |")
    pct = {n: [columns[n][s]["trained"]["pct"] for s in seeds] for n in names}
    rule = [first[s]["threshold"]["pct"] for s in seeds]
    means = [cell(*summary(pct[n])) for n in names]
    lines.append(
        f"| **mean of {len(seeds)}** | "
        + " | ".join(f"**{m}**" for m in means)
        + f" | {statistics.fmean(rule):+.2f}% |"
    )
    above = [
        f"{sum(p > 0 for p in pct[n])} / {sum(p > r for p, r in zip(pct[n], rule, strict=True))}"
        for n in names
    ]
    lines.append("| above always-accept / threshold | " + " | ".join(above) + " | |")
    gaps = []
    for n in names:
        if n == against:
            gaps.append("-")
            continue
        diff = [a - b for a, b in zip(pct[n], pct[against], strict=True)]
        low, mean, high = summary(diff)
        gaps.append(f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]")
    lines.append(f"| points vs `{against}` | " + " | ".join(gaps) + " | |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "columns", nargs="+", help="NAME=DIR[,DIR...]: seed_table --budgets folders of one learner"
    )
    parser.add_argument("--budgets", default="20,100", help="training days, e.g. 20,100")
    parser.add_argument("--against", default=None, help="the column gaps are measured to")
    args = parser.parse_args(argv)
    folders: dict[str, list[Path]] = {}
    for spec in args.columns:
        name, eq, folder = spec.partition("=")
        if not eq or not name or not folder:
            parser.error(f"columns are NAME=DIR, got {spec!r}")
        folders[name] = [Path(f) for f in folder.split(",")]
    against = args.against or next(iter(folders))
    if against not in folders:
        parser.error(f"--against {against!r} is not a column")
    for budget in parse_seeds(args.budgets):
        found = {n: read_budget(f, budget) for n, f in folders.items()}
        columns = {n: rows for n, rows in found.items() if rows is not None}
        missing = [n for n, rows in found.items() if rows is None]
        if against not in columns:
            print(f"after {budget} days: no table of {against}\n")
            continue
        print(
            f"**After {budget} training days**"
            + (f" (no table: {', '.join(missing)})" if missing else "")
        )
        print()
        print(budget_table(columns, against))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
